"""Compose a cluttered scene of annotated objects on a support, settled by physics (SPEC §9).

World frame as SPEC §0: the support's top at ``z = table_z`` (or a furniture unit's surface),
gravity along -z; the region is the rectangle ``config.region_center ± config.region_size / 2``
of that top. Each draw runs the stages in turn, each in its own module: where the scene stands
(:mod:`workers.scenes.site`), placement (:mod:`workers.scenes.placement`, or the pile's drops), the
settle and removal (:mod:`workers.scenes.scene_settle`), the certificate of the resting contacts
(:mod:`workers.scenes.contact_certificate`, SPEC §11a), then the contacts that reject a draw
(:mod:`workers.scenes.contacts`). Each object settles as its convex hull first; an object whose hull
the certificate does not prove gets its exact pieces (``exact``) and the draw settles again
from the same start; a draw where no exact body proves out is drawn again.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gpnet_datagen.schemas.config import SceneConfig
from gpnet_datagen.schemas.errors import MeshError, SceneError
from gpnet_datagen.workers.scenes.contact_certificate import Certificate, certify
from gpnet_datagen.workers.scenes.placement import draw_count, draw_mode, place_on_site
from gpnet_datagen.workers.scenes.scene_objects import SceneObject
from gpnet_datagen.workers.scenes.scene_settle import (
    Contacts,
    pile,
    settle_held,
    settle_on_site,
)
from gpnet_datagen.workers.scenes.site import Site, site_of

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Composition:
    """A settled scene. T_world_object : (K, 4, 4) float64, the k-th object has instance k+1;
    ``removed`` pairs (object id, reason) with reason "no_placement", "left_support",
    "below_support" or "no_headroom"; ``requested`` objects were drawn, ``redraws`` draws
    rejected before. ``bodies`` (K,) the body each object settled as ("hull" or "pieces"),
    ``contact_errors`` (K,) the certificate's worst contact distance from its real surface, m;
    ``settles`` the settles of the kept draw (1 + the fallbacks to pieces); ``hull_redraws`` of
    the ``redraws``, the draws placed again rather than decomposed (``config.hull_redraws``)."""

    mode: str
    requested: int
    object_ids: tuple[str, ...]
    T_world_object: np.ndarray
    removed: tuple[tuple[str, str], ...]
    redraws: int
    settle_steps: int
    bodies: tuple[str, ...] = ()
    contact_errors: tuple[float, ...] = ()
    settles: int = 1
    hull_redraws: int = 0


def compose_scene(
    object_ids: Sequence[str],
    load: Callable[[str], SceneObject],
    config: SceneConfig,
    table_z: float,
    rng: np.random.Generator,
    support: Any = None,
    headroom: float = 0.0,
    table_size: tuple[float, float] = (2.0, 2.0),
    exact: Callable[[str], SceneObject] | None = None,
    bound: float = 0.003,
    known: Callable[[str], bool | None] | None = None,
) -> Composition:
    """Draw, place and settle a scene; redraw (same mode) while too few objects stay, two
    interpenetrate by more than ``config.max_penetration``, or no exact body proves out;
    raise :class:`SceneError` after ``config.max_redraws`` redraws. ``table_z`` is the height
    the objects' stable poses rest on; ``support`` a furniture unit to stand them on instead
    of the table (SPEC §10), their tops ``headroom`` below the board above. ``load`` gives an
    object's first body (its hull), ``exact`` its exact pieces (raising :class:`MeshError`
    where none hold ``bound``, m, SPEC §11a); without ``exact`` the first bodies stand.
    ``exact`` is asked only for the objects whose own hull lies more than ``bound`` off their
    surface at a contact (a draw whose bodies only reach into each other is drawn again), the
    ones ``known`` (optional) says have no exact body first, then those it says have one."""
    site = site_of(config, table_z, support, headroom, table_size)
    mode = draw_mode(config, rng)
    reason = "too_few_objects"
    deferred = 0  # draws placed again rather than decomposed (config.hull_redraws)
    again: tuple[int, list[str]] | None = None  # the objects to place again
    for redraws in range(config.max_redraws + 1):
        if again is None:
            count = draw_count(mode, config, rng)
            ids = [object_ids[int(i)] for i in rng.integers(len(object_ids), size=count)]
        else:
            (count, ids), again = again, None
        objects = [load(i) for i in ids]
        start = rng.bit_generator.state
        settles = 0
        while True:  # settle, certify, hold or settle again with the unproven objects' pieces
            rng.bit_generator.state = start
            found: list[Contacts] = []
            T, kept, removed, steps = _draw(mode, objects, config, site, rng, found)
            settles += 1
            log.debug("scene draw %d: %s, %d of %d objects stay", redraws, mode, len(kept), count)
            if len(kept) < config.min_objects(mode):
                reason = "too_few_objects"
                break
            placed = [objects[i] for i in kept]
            certificate = certify(placed, T, site.boxes, found[0], bound, config.max_penetration)
            _log_certificate(redraws, placed, certificate)
            held = np.zeros(len(placed), bool)
            errors = certificate.worst.copy()
            for _ in range(config.max_holds):  # hold what carries a body on a bridging hull face
                holding = _holdable(placed, certificate, held, bound)
                if holding is None:
                    break
                held |= holding
                errors = np.where(holding, certificate.under, errors)  # its own rest, proven
                still = _still(certificate, held, found[0], len(placed))
                found = []
                T, stay, gone, more = settle_held(placed, T, held, config, site, found, still)
                settles, steps, removed = settles + 1, steps + more, removed + gone
                placed, held, errors = [placed[j] for j in stay], held[stay], errors[stay]
                fixed = (held | still)[stay]  # their contacts with each other are as proven
                kept = [kept[j] for j in stay]
                if len(kept) < config.min_objects(mode):
                    break
                certificate = certify(
                    placed, T, site.boxes, found[0], bound, config.max_penetration, held=held
                )
                _log_certificate(redraws, placed, certificate, held)
                errors = np.where(fixed, np.maximum(errors, certificate.worst), certificate.worst)
            if len(kept) < config.min_objects(mode):
                reason = "too_few_objects"
                break
            unproven = [kept[j] for j in np.flatnonzero(certificate.unproven)]
            # only an object whose own hull is off its surface at a contact needs its pieces;
            # bodies that reach into each other are redrawn (SPEC §9), never decomposed
            bridging = [
                kept[j]
                for j in np.flatnonzero(certificate.worst > bound)
                if objects[kept[j]].body == "hull" and not held[j]
            ]
            if not unproven or not bridging or exact is None:
                break
            # the same objects placed again, no pieces; never on the last draw, which the pieces
            # may still save
            if deferred < config.hull_redraws and redraws < config.max_redraws:
                deferred += 1
                log.debug("scene draw %d: placed again, not decomposed (%d)", redraws, deferred)
                reason, kept, again = "hull_unproven", [], (count, ids)
                break
            hulls = sorted({objects[i].object_id for i in bridging}, key=_known_order(known))
            try:  # those known to have no exact body first: a redraw that costs nothing
                swapped = {oid: exact(oid) for oid in hulls}
            except MeshError as err:  # no exact body within the bound: draw again
                log.debug("scene draw %d: %s", redraws, err)
                reason, kept = "interpenetrating", []
                break
            objects = [swapped[o.object_id] if i in bridging else o for i, o in enumerate(objects)]
        if len(kept) < config.min_objects(mode):
            continue
        if unproven:  # bodies already exact that interpenetrate (SPEC §9), or unproven
            reason = "interpenetrating"
            continue
        return Composition(
            mode=mode,
            requested=count,
            object_ids=tuple(objects[i].object_id for i in kept),
            T_world_object=T,
            removed=tuple(removed),
            redraws=redraws,
            settle_steps=steps,
            bodies=tuple("held" if h else o.body for o, h in zip(placed, held, strict=True)),
            contact_errors=tuple(float(e) for e in errors),
            settles=settles,
            hull_redraws=deferred,
        )
    raise SceneError(
        f"no {mode} scene kept {config.min_objects(mode)} or more objects on the support without "
        f"overlap in {config.max_redraws + 1} draws; widen scenes.region_size or raise "
        "scenes.max_redraws",
        reason=reason,
    )


def _holdable(
    placed: list[SceneObject], certificate: Certificate, held: np.ndarray, bound: float
) -> np.ndarray | None:
    """(K,) bool the objects to hold still as their exact meshes, or None where holding does
    not answer the certificate: every unproven object is a hull off its surface at a contact
    only on faces that face up (something rests on a bridging face of it; it rests on proven
    contacts itself), none only reaching into another."""
    unproven = certificate.unproven & ~held
    hull = np.array([o.body == "hull" for o in placed], bool)
    holding = unproven & hull & (certificate.worst > bound) & (certificate.under <= bound)
    if not unproven.any() or np.any(unproven & ~holding):
        return None
    return holding


def _still(certificate: Certificate, held: np.ndarray, contacts: Contacts, count: int):
    """(K,) bool the objects that need not move when the ``held`` (K,) ones are held: all but
    those touching a held object's bridging faces (``certificate.bridged``) and, through the
    resting ``contacts`` between objects, all that touch those (in turn)."""
    if certificate.bridged is None:
        return np.zeros(count, bool)
    moving = certificate.bridged[held].any(axis=0) & ~held
    pairs = contacts.pairs[np.all(contacts.pairs >= 0, axis=1)]
    while True:
        touched = np.zeros(count, bool)
        for a, b in pairs:
            touched[a] |= moving[b]
            touched[b] |= moving[a]
        grown = moving | (touched & ~held)
        if np.array_equal(grown, moving):
            return ~moving & ~held
        moving = grown


def _log_certificate(
    redraws: int,
    placed: list[SceneObject],
    certificate: Certificate,
    held: np.ndarray | None = None,
) -> None:
    log.debug(
        "scene draw %d: %s on %s (held %s), worst contact %s mm (%s under), reach %s mm",
        redraws,
        [o.object_id for o in placed],
        [o.body for o in placed],
        None if held is None else held.tolist(),
        np.round(certificate.worst * 1e3, 2).tolist(),
        np.round(certificate.under * 1e3, 2).tolist(),
        np.round(certificate.penetration * 1e3, 2).tolist(),
    )


def _known_order(
    known: Callable[[str], bool | None] | None,
) -> Callable[[str], tuple[int, str]]:
    """Sort key of object ids: 0 known to have no exact body, 1 known to have one, 2 not
    known yet (asking for it may pay a decomposition); then the id (a set's order is the
    process's hash seed's)."""

    def order(oid: str) -> tuple[int, str]:
        said = None if known is None else known(oid)
        return (2 if said is None else int(said)), oid

    return order


# VGN's packed scene (AuCoRoboticsMU/GP-net src/experiments/simulation.py:109-134, as
# ethz-asl/vgn src/vgn/simulation.py): x, y U(0.08, 0.22) of a 0.30 m workspace, so a 0.14 m
# square about its centre; 12 tries in all; a try that touches another object is dropped.
PACKED_REGION = np.array([0.14, 0.14])
PACKED_TRIES = 12


def packed_config(config: SceneConfig) -> SceneConfig:
    """The placement settings of a packed scene: the whole 14 cm square (no erosion), 12 tries
    in all, any gap between objects (none touching)."""
    return config.model_copy(
        update={
            "erosion": 0.0,
            "clearance": 1e-4,
            "max_tries": PACKED_TRIES,
            "max_object_tries": PACKED_TRIES,
        }
    )


def _draw(
    mode: str,
    objects: list[SceneObject],
    config: SceneConfig,
    site: Site,
    rng: np.random.Generator,
    contacts: list[Contacts],
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Place (arranged) or drop (piled) ``objects`` and settle them; as
    :func:`workers.scenes.scene_settle.settle_scene`, the objects never placed first among the
    removed, the resting contacts appended to ``contacts`` (indices among the kept)."""
    if mode == "piled":
        return pile(objects, config, site, rng, contacts)
    if mode == "pile":  # VGN's pile (the authors' generate_pile_scene)
        return pile(objects, config, site, rng, contacts, spread=1.0 / 6.0)
    if mode == "packed":  # VGN's packed (the authors' generate_packed_scene)
        config = packed_config(config)
        site = replace(site, size=np.minimum(site.size, PACKED_REGION))
    T, placed = place_on_site(objects, config, site, rng)
    skipped = [(o.object_id, "no_placement") for k, o in enumerate(objects) if k not in placed]
    T, kept, removed, steps = settle_on_site(
        [objects[k] for k in placed], T, config, site, contacts
    )
    if not contacts:
        contacts.append(Contacts.none())
    return T, [placed[k] for k in kept], skipped + removed, steps
