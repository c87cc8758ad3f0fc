"""The reference network of examples/train.py, importable where a checkpoint is used
(``datagen evaluate --policy model``). Needs PyTorch, the optional extra."""

from __future__ import annotations

import functools
from typing import Any

NETWORK = "gpnet-datagen-reference-encoder-decoder"  # the name checkpoints record


def build_model(channels: int = 16) -> Any:
    """A small fully-convolutional encoder-decoder: (B, 3, h, w) -> (B, 6, ~h, ~w) raw maps
    (q logit, 4 quaternion, width); two stride-2 convolutions down, two upsamplings back."""
    from torch import nn

    c = channels

    def conv(cin: int, cout: int, stride: int = 1) -> list:
        return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1), nn.ReLU(inplace=True)]

    up = functools.partial(nn.Upsample, scale_factor=2, mode="bilinear", align_corners=False)
    return nn.Sequential(
        *conv(3, c),
        *conv(c, 2 * c, stride=2),
        *conv(2 * c, 2 * c, stride=2),
        *conv(2 * c, 2 * c),
        up(),
        *conv(2 * c, c),
        up(),
        *conv(c, c),
        nn.Conv2d(c, 6, 1),
    )


def predict(model: Any, image: Any) -> dict[str, Any]:
    """Per-pixel outputs for ``image`` (B, 3, h, w): ``q_logit`` (B, h, w), ``quaternion``
    (B, h, w, 4) unit length, ``width`` (B, h, w) metres."""
    import torch.nn.functional as F

    out = model(image)
    if out.shape[-2:] != image.shape[-2:]:  # sizes not divisible by 4
        out = F.interpolate(out, size=image.shape[-2:], mode="bilinear", align_corners=False)
    quaternion = F.normalize(out[:, 1:5], dim=1, eps=1e-6).permute(0, 2, 3, 1)
    return {"q_logit": out[:, 0], "quaternion": quaternion, "width": out[:, 5]}


# ---- the authors' network: torchvision's fcn_resnet50 with GP-net's heads -------------------

FCN_RESNET50 = "fcn-resnet50"  # what checkpoints of it record
NETS = {"reference": NETWORK, FCN_RESNET50: FCN_RESNET50}  # --net choice -> recorded name
OUTPUTS = 6  # q logit, quaternion (4), width: the authors' num_classes (GP-net src/model.py)


def build_network(name: str, channels: int = 16) -> Any:
    """The network a checkpoint's ``network`` names (or a ``--net`` choice): the reference
    encoder-decoder (``channels`` wide) or :func:`fcn_resnet50`; ``ValueError`` for another."""
    if name in (NETWORK, "reference"):
        return build_model(channels)
    if name == FCN_RESNET50:
        return fcn_resnet50(OUTPUTS)
    raise ValueError(f"network {name!r}: not one of {sorted({NETWORK, *NETS})}")


def fcn_resnet50(outputs: int = OUTPUTS) -> Any:
    """The authors' GP-net network (AuCoRoboticsMU/GP-net src/model.py: torchvision's
    ``fcn_resnet50`` with ``num_classes`` 6, no auxiliary head), written here in plain torch
    with torchvision's module names, so that its ``state_dict`` has the same keys and shapes
    as ``torchvision.models.segmentation.fcn_resnet50(weights=None, weights_backbone=None,
    num_classes=outputs)``'s (the authors save that dict as ``ros-gpnet.pt``).

    (B, 3, H, W) -> (B, outputs, H, W) raw maps: a ResNet-50 whose last two stages are
    dilated (output stride 8), the FCN head (3 x 3 conv to 512, batch norm, ReLU, dropout
    0.1, 1 x 1 conv), bilinear upsampling to the input's size. Initialised as torchvision
    initialises it without weights (Kaiming-normal convolutions, unit batch norms); no
    pretrained weights are fetched."""
    import torch.nn.functional as F
    from torch import nn

    class Bottleneck(nn.Module):
        expansion = 4

        def __init__(self, inplanes: int, planes: int, stride: int, dilation: int, down: bool):
            super().__init__()
            out = planes * self.expansion
            self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.conv2 = nn.Conv2d(
                planes, planes, 3, stride, padding=dilation, dilation=dilation, bias=False
            )
            self.bn2 = nn.BatchNorm2d(planes)
            self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
            self.bn3 = nn.BatchNorm2d(out)
            self.relu = nn.ReLU(inplace=True)
            self.downsample = (
                nn.Sequential(nn.Conv2d(inplanes, out, 1, stride, bias=False), nn.BatchNorm2d(out))
                if down
                else None
            )

        def forward(self, x):
            identity = x if self.downsample is None else self.downsample(x)
            y = self.relu(self.bn1(self.conv1(x)))
            y = self.relu(self.bn2(self.conv2(y)))
            return self.relu(self.bn3(self.conv3(y)) + identity)

    class Backbone(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
            self.bn1 = nn.BatchNorm2d(64)
            self.relu = nn.ReLU(inplace=True)
            self.maxpool = nn.MaxPool2d(3, 2, 1)
            inplanes, dilation = 64, 1
            # (planes, blocks, stride, dilate): torchvision's replace_stride_with_dilation
            # [False, True, True] for FCN
            for n, (planes, blocks, stride, dilate) in enumerate(
                ((64, 3, 1, False), (128, 4, 2, False), (256, 6, 2, True), (512, 3, 2, True)),
                start=1,
            ):
                previous = dilation
                if dilate:
                    dilation, stride = dilation * stride, 1
                down = stride != 1 or inplanes != planes * 4
                layers = [Bottleneck(inplanes, planes, stride, previous, down)]
                inplanes = planes * 4
                layers += [
                    Bottleneck(inplanes, planes, 1, dilation, False) for _ in range(1, blocks)
                ]
                setattr(self, f"layer{n}", nn.Sequential(*layers))

        def forward(self, x):
            x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
            return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    class FCN(nn.Module):
        def __init__(self):
            super().__init__()
            self.backbone = Backbone()
            self.classifier = nn.Sequential(
                nn.Conv2d(2048, 512, 3, padding=1, bias=False),
                nn.BatchNorm2d(512),
                nn.ReLU(),
                nn.Dropout(0.1),
                nn.Conv2d(512, outputs, 1),
            )

        def forward(self, x):
            y = self.classifier(self.backbone(x))
            return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)

    model = FCN()
    for m in model.backbone.modules():  # torchvision's ResNet init; the head keeps torch's
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
    return model
