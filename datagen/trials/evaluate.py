"""``datagen evaluate``: the paper's simulated grasp trials (SPEC §13) over a catalogue, one
Ray task per object's trials, with success rates and their 95 % Wilson intervals.

Every object is prepared and annotated as for the dataset (the same run config); each trial is
seeded by (seed, object, trial) alone, so the same arguments give the same trials and results
with any number of workers.
"""

from __future__ import annotations

import contextlib
import html
import os
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.datagen.inspection.audit import wilson_interval
from gpnet_datagen.datagen.trials.trial import (
    DECILES,
    Choice,
    Protocol,
    TrialView,
    epsilon_decile,
    run_trials,
)
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.errors import MeshError, SceneError
from gpnet_datagen.schemas.evaluate import (
    TRIAL_OUTCOMES,
    EvaluationReport,
    RateInterval,
    TrialConfig,
    TrialResult,
)
from gpnet_datagen.schemas.sources import CatalogueEntry, SourceBundle
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.mesh.mesh_io import read_bundle


@contextlib.contextmanager
def local_ray(workers: int) -> Iterator[None]:
    """Ray for the trials' tasks: the cluster RAY_ADDRESS names, else a local instance of
    ``workers`` CPUs, stopped at the end."""
    import ray

    own = not os.environ.get("RAY_ADDRESS")
    if own:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        yield
    finally:
        if own:
            ray.shutdown()


class Runner:
    """The one dispatch of the trials' tasks: in this process (``workers`` 1) or as Ray tasks
    on a local cluster of ``workers`` CPUs (or the one RAY_ADDRESS names), started on first
    use and stopped with the runner. Results come back in the order of the calls."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._ray: contextlib.ExitStack | None = None
        self.cpu_seconds = 0.0  # in-process: the CPU seconds of the calls

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ray is not None:
            self._ray.close()

    def map(
        self,
        fn: Any,
        calls: list[tuple[Any, ...]],
        shared: tuple[Any, ...] = (),
        done: Any = None,
    ) -> list[Any]:
        """``fn(*call, *shared)`` for each call (``shared`` sent once to the cluster);
        ``done`` (optional) is called after each result."""
        if self.workers <= 1:
            out = []
            cpu = time.process_time()
            for call in calls:
                out.append(fn(*call, *shared))
                if done is not None:
                    done()
            self.cpu_seconds += time.process_time() - cpu
            return out
        import ray

        if self._ray is None:
            self._ray = contextlib.ExitStack()
            self._ray.enter_context(local_ray(self.workers))
        task = ray.remote(max_retries=2)(fn)
        refs = [ray.put(s) for s in shared]
        index = {task.remote(*call, *refs): k for k, call in enumerate(calls)}
        results: list[Any] = [None] * len(calls)
        pending = list(index)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            results[index[ready[0]]] = ray.get(ready[0])
            if done is not None:
                done()
        return results


def rate(successes: int, trials: int) -> RateInterval:
    """A success rate with its Wilson 95 % interval (None where there were no trials)."""
    if trials == 0:
        return RateInterval(successes=0, trials=0, rate=None, low=None, high=None)
    low, high = wilson_interval(successes, trials)
    return RateInterval(
        successes=successes, trials=trials, rate=successes / trials, low=low, high=high
    )


def object_trials(
    source: SourceBundle | CatalogueEntry, object_id: str, protocol: Protocol
) -> tuple[str, list[TrialResult] | str, dict[str, bytes]]:
    """One object's trials: (object id, its results or why it could not be annotated, a
    PNG of its first trial of each outcome). Runs in a Ray task or in this process."""
    outcome = annotate_task(source, object_id, protocol)[1]
    if isinstance(outcome, str):
        return object_id, outcome, {}
    pictures: dict[str, bytes] = {}

    def keep(seen: TrialView, choice: Choice, result: TrialResult) -> None:
        if result.outcome not in pictures:
            pictures[result.outcome] = trial_picture(seen, choice, result)

    try:
        results = run_trials(outcome, protocol, keep)
    except SceneError as err:
        return object_id, f"{err.reason}: {err.message}", {}
    return object_id, results, pictures


def trial_picture(seen: TrialView, choice: Choice, result: TrialResult) -> bytes:
    """PNG of a trial: the noisy depth in jet, the object's outline, the executed proposal's
    contact (a dot) and closing axis (a line to the other contact), and its outcome."""
    import cv2

    from gpnet_datagen.render.cameras import project
    from gpnet_datagen.storage.loaders.transforms import jet
    from gpnet_datagen.workers.grasps.proposals import Proposals, camera_grasps

    image = np.ascontiguousarray(jet(seen.depth)[..., ::-1])  # BGR for OpenCV
    outline, _ = cv2.findContours(
        (seen.view.instance > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    cv2.drawContours(image, outline, -1, (255, 255, 255), 1)
    k = result.proposal
    if len(choice.proposals) > k:
        p = choice.proposals
        best = Proposals(p.uv[k : k + 1], p.q[k : k + 1], p.quaternion[k : k + 1],
                         p.width[k : k + 1])  # fmt: skip
        T = camera_grasps(best, seen.depth, seen.camera.intrinsics)[0]
        if np.isfinite(T).all():
            far = T[:3, 3] + 0.5 * best.width[0] * T[:3, 0]
            near = T[:3, 3] - 0.5 * best.width[0] * T[:3, 0]
            (a, b) = project(np.stack([near, far]), seen.camera.intrinsics)
            colour = (0, 200, 0) if result.outcome == "success" else (0, 0, 230)
            cv2.line(image, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), colour, 2)
            cv2.circle(image, (int(a[0]), int(a[1])), 4, colour, -1)
    proposal = f", proposal {k}" if k else ""
    label = f"{result.object_id} trial {result.trial}{proposal}: {result.outcome}"
    cv2.putText(
        image, label, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2,
    )  # fmt: skip
    ok, png = cv2.imencode(".png", image)
    assert ok
    return png.tobytes()


def evaluate(
    entries: list[CatalogueEntry],
    ids: list[str],
    protocol: Protocol,
    workers: int = 1,
    progress: bool = False,
) -> tuple[EvaluationReport, dict[str, bytes]]:
    """The trials of every entry: the report and one picture of each outcome (the first
    object's, in catalogue order, that had it). ``workers`` > 1 runs one Ray task per object
    on a local cluster of that many CPUs (or the one RAY_ADDRESS names); 1 runs them here."""
    from tqdm import tqdm

    started = time.perf_counter()
    bar = tqdm(total=len(entries), unit="object", disable=not progress, dynamic_ncols=True)
    config, policy, trials = protocol.config, protocol.policy, protocol.trials
    calls = [(_bundle(e, config), oid) for e, oid in zip(entries, ids, strict=True)]
    with Runner(workers) as runner:
        outs = runner.map(object_trials, calls, (protocol,), lambda: bar.update(1))
    cpu_seconds = runner.cpu_seconds
    outputs = {out[0]: out for out in outs}
    bar.close()
    results = [r for oid in ids if isinstance(outputs[oid][1], list) for r in outputs[oid][1]]
    judged = judged_results(results, trials)
    failures = {oid: out for oid in ids if isinstance(out := outputs[oid][1], str)}
    if not results:
        shown = "; ".join(f"{k}: {v}" for k, v in list(failures.items())[:5])
        raise ValueError(f"no object of the catalogue could be used for trials ({shown})")
    pictures: dict[str, bytes] = {}
    for oid in ids:
        for outcome, png in outputs[oid][2].items():
            pictures.setdefault(outcome, png)
    seconds = time.perf_counter() - started
    trial_seconds = sum(r.seconds for r in results)
    per_object = {
        oid: success_rate(judged_results(rs, trials))
        for oid in ids
        if isinstance(rs := outputs[oid][1], list)
    }
    deciles = []
    if policy == "labels":
        for d in range(DECILES):
            executed = [
                r for r in results if r.epsilon is not None and epsilon_decile(r.epsilon) == d
            ]
            deciles.append(rate(sum(r.outcome == "success" for r in executed), len(executed)))
    cores = cpu_seconds if workers <= 1 else seconds * workers
    report = EvaluationReport(
        policy=policy,
        protocol=trials.protocol,
        seed=protocol.seed,
        trials_per_object=trials.trials,
        config=trials,
        overall=success_rate(judged),
        per_object=per_object,
        outcomes={k: sum(r.outcome == k for r in results) for k in TRIAL_OUTCOMES},
        per_decile=deciles,
        failures=failures,
        seconds_per_trial=trial_seconds / len(results),
        trials_per_core_second=len(results) / cores if cores > 0 else 0.0,
        results=results,
    )
    return report, pictures


def judged_results(results: list[TrialResult], trials: TrialConfig) -> list[TrialResult]:
    """The results a rate counts: every one, or under ``execute`` 'all' (the authors' rate,
    the mean over every executed grasp) those that executed a grasp."""
    if trials.execute == "all":
        return [r for r in results if r.outcome != "no_proposal"]
    return results


def success_rate(results: list[TrialResult]) -> RateInterval:
    """The share of ``results`` that succeeded, with its Wilson interval."""
    return rate(sum(r.outcome == "success" for r in results), len(results))


def _bundle(entry: CatalogueEntry, config: RunConfig) -> SourceBundle | CatalogueEntry:
    if entry.transport != "bytes":
        return entry
    return read_bundle(entry.location, entry.source, **config.storage.options_for(entry.location))


def _percent(interval: RateInterval) -> str:
    if interval.rate is None:
        return "-"
    return f"{100 * interval.rate:5.1f} % [{100 * interval.low:.1f}, {100 * interval.high:.1f}]"  # type: ignore[operator]


def format_report(report: EvaluationReport) -> str:
    """The report as a table: overall, outcomes, per object, per ε decile (labels)."""
    n = report.overall.trials
    what = (
        "clutter removal"
        if report.clutter is not None
        else f"{report.trials_per_object} trials per object"
    )
    table = ", ".join(f"{k} {v}" for k, v in report.config.table().items() if k != "protocol")
    lines = [
        f"policy {report.policy}, {what}, seed {report.seed}, protocol {report.protocol}",
        f"protocol {report.protocol}: {table}",
        f"{'success':<24}{report.overall.successes:>6} of {n:<6}{_percent(report.overall)}",
    ]
    for outcome, count in report.outcomes.items():
        lines.append(f"  {outcome:<22}{count:>6}   {TRIAL_OUTCOMES[outcome]}")
    lines.append(f"{'seconds per trial':<24}{report.seconds_per_trial:>10.2f}")
    lines.append(f"{'trials per core-second':<24}{report.trials_per_core_second:>10.2f}")
    lines.append("per object:" if report.per_object else "failures:" if report.failures else "")
    for oid, interval in report.per_object.items():
        lines.append(
            f"  {oid:<22}{interval.successes:>6} of {interval.trials:<6}{_percent(interval)}"
        )
    for oid, reason in report.failures.items():
        lines.append(f"  {oid:<22}not used: {reason}")
    if report.clutter is not None:
        c = report.clutter
        lines.append(
            f"clutter removal: {c.scenes} scenes, {c.cleared:.1f} % of their objects cleared"
        )
        for scene in c.per_scene:
            lines.append(
                f"  {scene.scene_id:<22}{scene.removed} of {scene.objects} removed in "
                f"{scene.attempts} attempts ({', '.join(scene.outcomes)})"
            )
    if report.per_decile:
        lines.append("success by the executed row's ε decile:")
        for d, interval in enumerate(report.per_decile):
            span = f"{d / DECILES:.1f}-{(d + 1) / DECILES:.1f}"
            lines.append(
                f"  ε {span:<18}{interval.successes:>6} of {interval.trials:<6}{_percent(interval)}"
            )
    return "\n".join(lines)


def write_page(report: EvaluationReport, pictures: dict[str, bytes], folder: Path) -> Path:
    """An HTML page of the report in ``folder``, with a picture of one trial of each
    outcome; returns the page's path."""
    folder.mkdir(parents=True, exist_ok=True)
    figures = []
    for outcome in TRIAL_OUTCOMES:
        if outcome in pictures:
            (folder / f"{outcome}.png").write_bytes(pictures[outcome])
            figures.append(
                f'<figure><img src="{outcome}.png" width="480" alt="{outcome}">'
                f"<figcaption>{html.escape(outcome)}: {html.escape(TRIAL_OUTCOMES[outcome])}"
                "</figcaption></figure>"
            )
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>datagen evaluate</title>"
        "<style>body{font-family:sans-serif;margin:2em}figure{display:inline-block;margin:.5em}"
        "</style></head><body><h1>Simulated grasp trials</h1>"
        f"<pre>{html.escape(format_report(report))}</pre>{''.join(figures)}</body></html>"
    )
    path = folder / "index.html"
    path.write_text(page)
    return path


def annotate_task(
    source: SourceBundle | CatalogueEntry, object_id: str, protocol: Protocol
) -> tuple[str, Any]:
    """(object id, its annotation or why it has none), as the dataset annotates it."""
    config = protocol.config
    if isinstance(source, CatalogueEntry):
        source = read_bundle(
            source.location, source.source, **config.storage.options_for(source.location)
        )
    try:
        return object_id, annotate_object(
            source, config.annotation, protocol.seed, object_id=object_id, hand=protocol.hand()
        )
    except MeshError as err:
        return object_id, f"{err.reason}: {err.message}"


def scene_task(scene_id: str, records: dict[str, Any], protocol: Protocol) -> dict:
    """One clutter scene's removal (:func:`datagen.trials.clutter_trials.clear_scene`)."""
    from gpnet_datagen.datagen.trials.clutter_trials import clear_scene
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects

    objects = AnnotatedObjects(records.__getitem__)
    try:
        return clear_scene(scene_id, sorted(records), objects, protocol)
    except SceneError as err:
        return {"scene_id": scene_id, "failed": f"{err.reason}: {err.message}"}


def evaluate_clutter(
    entries: list[CatalogueEntry],
    ids: list[str],
    protocol: Protocol,
    scenes: int,
    workers: int = 1,
) -> EvaluationReport:
    """Clutter removal on ``scenes`` scenes composed (``config.scenes``, ``config.furniture``)
    from the annotated entries: annotations first, then one task per scene."""
    from gpnet_datagen.schemas.evaluate import ClutterSummary, SceneClearance
    from gpnet_datagen.storage.layout import scene_id as scene_name

    started = time.perf_counter()
    config = protocol.config
    scene_ids = [f"trial-{scene_name(i)}" for i in range(scenes)]
    with Runner(workers) as runner:
        calls = [(_bundle(e, config), i) for e, i in zip(entries, ids, strict=True)]
        annotated = dict(runner.map(annotate_task, calls, (protocol,)))
        records = {k: v for k, v in annotated.items() if not isinstance(v, str)}
        if not records:
            raise ValueError("no object of the catalogue could be used for scenes")
        outs = runner.map(scene_task, [(s,) for s in scene_ids], (records, protocol))
    failures = {k: v for k, v in annotated.items() if isinstance(v, str)}
    failures |= {o["scene_id"]: o["failed"] for o in outs if "failed" in o}
    cleared = [SceneClearance(**o) for o in outs if "failed" not in o]
    if not cleared:
        raise ValueError(f"no scene could be composed ({'; '.join(failures.values())})")
    attempts = sum(c.attempts for c in cleared)
    successes = sum(c.successes for c in cleared)
    outcomes = Counter(o for c in cleared for o in c.outcomes)
    seconds = time.perf_counter() - started
    return EvaluationReport(
        policy=protocol.policy,
        protocol=protocol.trials.protocol,
        seed=protocol.seed,
        trials_per_object=0,
        config=protocol.trials,
        overall=rate(successes, attempts),
        per_object={},
        outcomes={k: outcomes.get(k, 0) for k in TRIAL_OUTCOMES},
        failures=failures,
        seconds_per_trial=sum(c.seconds for c in cleared) / max(attempts, 1),
        trials_per_core_second=attempts / (seconds * max(workers, 1)),
        results=[],
        clutter=ClutterSummary(
            scenes=len(cleared),
            success=rate(successes, attempts),
            cleared=100.0 * sum(c.removed for c in cleared) / sum(c.objects for c in cleared),
            per_scene=cleared,
        ),
    )
