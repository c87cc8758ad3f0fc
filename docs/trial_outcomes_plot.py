"""Draw docs/trial-outcomes.png: one trial of each outcome, as ``datagen evaluate --out``
pictures them, from a committed report.

    python docs/trial_outcomes_plot.py [JSON] [--out docs/trial-outcomes.png] [--panels 4]

JSON is what ``datagen evaluate --json`` wrote on the default catalogue (the committed one,
docs/trial-outcomes.json, by ``datagen evaluate --policy oracle --protocol strict
--max-objects 2 --trials 8 --json docs/trial-outcomes.json``). For the first result of each
outcome (in the order of ``schemas.evaluate.TRIAL_OUTCOMES``) the trial is run again from the
report's seed, policy and protocol (a trial is seeded by (seed, object, trial) alone, so it is
the same trial), pictured, and the pictures are tiled two a row at 400 × 300 pixels.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from gpnet_datagen.datagen.catalogue import default_catalogue, object_ids, resolve_catalogue
from gpnet_datagen.datagen.trials.evaluate import annotate_task, trial_picture
from gpnet_datagen.datagen.trials.trial import Protocol, run_trials
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.evaluate import TRIAL_OUTCOMES, EvaluationReport, TrialResult

HERE = Path(__file__).resolve().parent
TILE = (400, 300)  # width, height of one picture, pixels


def pictures(report: EvaluationReport, panels: int) -> list[np.ndarray]:
    """The pictures (BGR, TILE) of the report's first trial of each outcome, at most
    ``panels``."""
    firsts: dict[str, TrialResult] = {}
    for result in report.results:
        firsts.setdefault(result.outcome, result)
    chosen = [firsts[o] for o in TRIAL_OUTCOMES if o in firsts][:panels]
    entries = resolve_catalogue(str(default_catalogue())).entries
    by_id = dict(zip(object_ids(entries), entries, strict=True))
    out = []
    for wanted in chosen:
        trials = report.config.model_copy(update={"trials": wanted.trial + 1})
        protocol = Protocol(RunConfig(), report.policy, trials, report.seed)
        _, record = annotate_task(by_id[wanted.object_id], wanted.object_id, protocol)
        shot: list[bytes] = []

        def keep(seen, choice, result, wanted=wanted, shot=shot):
            same = (result.trial, result.proposal) == (wanted.trial, wanted.proposal)
            if same and result.outcome == wanted.outcome:
                shot.append(trial_picture(seen, choice, result))

        run_trials(record, protocol, keep)
        if not shot:
            raise SystemExit(f"{wanted.object_id} trial {wanted.trial} did not repeat")
        image = cv2.imdecode(np.frombuffer(shot[0], np.uint8), cv2.IMREAD_COLOR)
        out.append(cv2.resize(image, TILE, interpolation=cv2.INTER_AREA))
    return out


def tile(images: list[np.ndarray]) -> np.ndarray:
    """Two pictures a row (a blank one fills an odd row)."""
    if len(images) % 2:
        images = [*images, np.full_like(images[0], 255)]
    rows = [np.hstack(images[i : i + 2]) for i in range(0, len(images), 2)]
    return np.vstack(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("json", nargs="?", type=Path, default=HERE / "trial-outcomes.json")
    parser.add_argument("--out", type=Path, default=HERE / "trial-outcomes.png")
    parser.add_argument("--panels", type=int, default=4)
    args = parser.parse_args(argv)
    report = EvaluationReport.model_validate_json(args.json.read_text())
    image = tile(pictures(report, args.panels))
    ok, png = cv2.imencode(".png", image)
    assert ok
    args.out.write_bytes(png.tobytes())
    print(f"{args.out}: {image.shape[1]} x {image.shape[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
