"""A checkpoint's dict is checked field by field before the network is built from it: a
malformed one (a field missing or of another kind) is refused naming the field, and
``datagen evaluate --policy model`` says so in one line, exit status 2, before any trial."""

from __future__ import annotations

import io

import pytest

from gpnet_datagen.datagen.cli import main

torch = pytest.importorskip("torch", reason="needs the optional extra gpnet-datagen[torch]")


@pytest.fixture(scope="module")
def content(tmp_path_factory) -> dict:
    """A sound checkpoint's dict, as examples/train.py --save writes it (4 channels)."""
    from gpnet_datagen.datagen.trials.checkpoint import save_checkpoint
    from gpnet_datagen.datagen.trials.network import build_model

    path = tmp_path_factory.mktemp("checkpoint") / "net.pt"
    save_checkpoint(path, build_model(4), 4, 0.25, "0" * 64, 3)
    return torch.load(path, map_location="cpu", weights_only=True)


def as_bytes(content: dict) -> bytes:
    buffer = io.BytesIO()
    torch.save(content, buffer)
    return buffer.getvalue()


def test_a_sound_checkpoint_reads(content):
    from gpnet_datagen.datagen.trials.checkpoint import read_checkpoint

    assert read_checkpoint(as_bytes(content))["channels"] == 4


@pytest.mark.parametrize(
    ("change", "said"),
    [
        ({"channels": None}, "no `channels`"),
        ({"channels": "eight"}, "`channels` is 'eight', not a whole number >= 1"),
        ({"channels": 4.0}, "`channels` is 4.0"),
        ({"channels": 0}, "`channels` is 0"),
        ({"channels": True}, "`channels` is True"),
        ({"scale": None}, "no `scale`"),
        ({"scale": "0.25"}, "`scale` is '0.25', not a number in (0, 1]"),
        ({"scale": 0.0}, "`scale` is 0.0"),
        ({"steps": -1}, "`steps` is -1"),
        ({"config_digest": 7}, "`config_digest` is 7, not a string"),
        ({"state_dict": None}, "no `state_dict`"),
        ({"state_dict": [1, 2]}, "`state_dict` is list, not a dict of tensors"),
    ],
)
def test_a_malformed_checkpoint_is_refused_naming_its_field(
    content, tmp_path, capsys, change, said
):
    from gpnet_datagen.datagen.trials.checkpoint import CheckpointError, read_checkpoint

    bad = dict(content)
    for field, value in change.items():
        if value is None:
            del bad[field]
        else:
            bad[field] = value
    with pytest.raises(CheckpointError, match="net.pt: ") as refused:
        read_checkpoint(as_bytes(bad), "net.pt")
    assert said in str(refused.value)
    path = tmp_path / "net.pt"
    path.write_bytes(as_bytes(bad))
    assert main(["evaluate", "--policy", "model", "--checkpoint", str(path), "-q"]) == 2
    err = capsys.readouterr().err
    assert said in err and len(err.strip().splitlines()) == 1, err
