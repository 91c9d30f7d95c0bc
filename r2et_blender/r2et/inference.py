"""What both R²ET backends (torch: :mod:`.model`, numpy: :mod:`.numpy_model`) do around the
networks: pick φ_A / φ_B, put the motion in the networks' input form (root relative to the
facing frame), run the networks over frames in chunks, and turn their outputs into a
:class:`RetargetResult` (facing yaw restored, blended, Copy's root trajectory, intermediates kept
in ``info`` for re-blending). torch-free.
"""
from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from ..core import canonical, residual_checks
from ..core import quaternion as Q
from ..core import skeleton, temporal
from ..core.blend import blend_coefficients, blend_numpy
from ..core.root_motion import facing_relative, with_facing
from ..core.types import Character, Motion, RetargetResult

NUM_JOINTS = skeleton.NUM_JOINTS
DEFAULT_SMOOTHING_S = 0.05
"""σ (seconds) of the Gaussian that smooths the networks' residuals and gate over time
(:func:`smooth_residual`; 1.5 frames at 30 fps); 0 turns it off."""
class Networks(Protocol):
    """The two stages of a backend's networks, on one chunk of frames (float32 inputs, batch 1)."""

    def skeleton(self, q: np.ndarray, g_a: np.ndarray, g_b: np.ndarray) -> np.ndarray:
        """ΔF_s: q^γ (1, T, 22, 4) of q (1, T, 22, 4) and the offsets γ_A, γ_B (1, 22, 3)."""

    def shape(self, q_sem: np.ndarray, g_b: np.ndarray, p_a: np.ndarray, p_b: np.ndarray,
              contact: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """ΔF_g and F_w on q^γ: (q^{γ+φ} (1, T, 22, 4), w (1, T, 22)); ``contact`` maps q^γ to the
        chunk's contact features (see :class:`ContactInputs`)."""


class InferenceSettings:
    """What both R²ET methods hold besides their networks: the blend (strength k, per-joint user
    weights and modes), φ_A for motions without a performer body, the chunk size, the
    residual smoothing (seconds), whether the contact step (:mod:`.contact_step`) rests touching
    hands on the body, whether the contact guard (:mod:`.contact_guard`) checks the shape
    correction, whether the do-no-harm checks (:mod:`.residual_checks`) run and whether, with
    them, the push-out (:mod:`.push_out`) corrects the arms, and whether a performer without a
    body gets one fitted to its skeleton (:mod:`..core.performer_body`)."""

    def _set_inference(self, strength: float, joint_weights, joint_modes, source_shape, chunk_frames: int,
                       smoothing_s: float, meta: dict, guard: bool = True, contact_step: bool = True,
                       checks: bool = True, push_out: bool = True, fit_performer: bool = True,
                       carry_claps: bool = True, push_upper_arms: bool = True, semantic_refine: bool = True) -> None:
        from ..core.contact_guard import DEFAULT_REST_M, DEFAULT_TOLERANCE_M
        from ..core.push_out import DEFAULT_MARGIN_M

        self.strength = float(strength)
        self.guard = bool(guard)
        self.contact_step = bool(contact_step)
        self.checks = bool(checks)
        """Whether the do-no-harm checks (:mod:`.residual_checks`, the Copy guard) run."""
        self.push_out = bool(push_out)
        """With the checks: whether the push-out (:mod:`.push_out`) takes the arms out of the body
        in place of the shape module's arm correction."""
        self.fit_performer = bool(fit_performer)
        """Whether a motion without a performer body gets one fitted to its skeleton
        (:mod:`..core.performer_body`) for finding the performer's contacts."""
        self.carry_claps = bool(carry_claps)
        """With the checks and the push-out: whether the hands are held together where the
        performer's touch each other (:func:`..core.self_contacts.clap_weight`,
        :func:`..core.push_out.hold_together`, the wrists as far apart as the performer's) and
        the contact step gives way there; ``r2et_no_claps`` turns it off."""
        self.push_upper_arms = bool(push_upper_arms)
        """With the push-out: whether it also takes the upper arms out of the body's side
        (:mod:`..core.arm_samples`); ``r2et_no_upper`` turns it off."""
        self.semantic_refine = bool(semantic_refine)
        """With the checks: whether the arms of q^γ are turned nearer the performer's joint
        distances (:mod:`..core.semantic_refine`); ``r2et_no_refine`` turns it off."""
        self.push_margin = DEFAULT_MARGIN_M
        """The push-out's target distance to the body's coarse hulls (metres)."""
        self.guard_tolerance = DEFAULT_TOLERANCE_M
        """How much deeper (metres) the shape correction may take an arm than q^γ had it."""
        self.guard_rest = DEFAULT_REST_M
        """How deep (metres) a hand and a forearm may rest in the body whatever q^γ did."""
        self.joint_weights = joint_weights
        self.joint_modes = joint_modes
        blend_coefficients(joint_weights, joint_modes)  # validate early
        self.source_shape = source_shape
        self.chunk_frames = int(chunk_frames)
        self.smoothing_s = float(smoothing_s)
        self.meta = meta


def character_shape(character: Character) -> np.ndarray:
    """φ (22, 3) of a character: :func:`.body.shape_descriptor` of its T-pose mesh, zeros
    without a mesh."""
    if not character.has_mesh:
        return np.zeros((NUM_JOINTS, 3))
    from ..core.body import shape_descriptor

    return np.asarray(shape_descriptor(character.vertices, character.weights), dtype=np.float64)


def shapes(motion: Motion, character: Character, source_shape, phi_mean: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(φ_A, φ_B): φ_A from the performer's body when the motion carries it, else
    ``source_shape``, else the training data's mean; both zero for a target without a mesh."""
    phi_b = character_shape(character)
    if not character.has_mesh:
        return np.zeros((NUM_JOINTS, 3)), phi_b
    if motion.source is not None and motion.source.has_mesh:
        return character_shape(motion.source), phi_b
    if source_shape is not None:
        return np.asarray(source_shape, dtype=np.float64).reshape(NUM_JOINTS, 3), phi_b
    return np.asarray(phi_mean, dtype=np.float64), phi_b


_GEOMETRY_CACHE: dict[tuple, tuple] = {}
_FITTED: dict[bytes, Character] = {}
_TEMPLATES: list = []
PERFORMER_BODIES = "performer_bodies.npz"
"""File name of the shipped body templates in ``models/`` (:mod:`..core.performer_body`)."""


def performer_templates() -> list:
    """The shipped :class:`..core.performer_body.BodyTemplate` list (loaded once); empty when
    the file is not there (a checkout without it: the performer then stays without a body)."""
    if not _TEMPLATES:
        from ..core import performer_body
        from ..paths import bundled_model

        path = bundled_model(PERFORMER_BODIES)
        if path is not None:
            _TEMPLATES.extend(performer_body.load_templates(path))
    return _TEMPLATES


def performer(motion: Motion, character: Character, fit: bool = True) -> tuple[Character | None, str | None]:
    """(the performer's body, where it comes from): ``motion.source`` when it has a mesh
    ("mesh"); else, with ``fit`` and a target with a mesh (only then are contacts looked for),
    a template fitted to the performer's skeleton (``"fitted <template>"``, cached by the
    offsets); else (None, None)."""
    if motion.source is not None and motion.source.has_mesh:
        return motion.source, "mesh"
    if not fit or not character.has_mesh or not performer_templates():
        return None, None
    from ..core import performer_body

    key = np.asarray(motion.offsets, dtype=np.float64).tobytes()
    hit = _FITTED.get(key)
    if hit is None:
        present = motion.source.present if motion.source is not None else None
        hit, _name = performer_body.fitted_performer(performer_templates(), motion.offsets, present)
        if len(_FITTED) >= 8:
            _FITTED.pop(next(iter(_FITTED)))
        _FITTED[key] = hit
    return hit, hit.name


def _cached_geometry(kind: str, character: Character, build):
    """``build()`` for ``character``, cached for the last few characters, keyed by ``kind`` and
    the identity of its mesh arrays (the cache holds them, so an identity cannot be reused by
    other arrays while its entry lives)."""
    arrays = (character.vertices, character.weights, character.offsets)
    key = (kind,) + tuple(id(a) for a in arrays)
    hit = _GEOMETRY_CACHE.get(key)
    if hit is None:
        if len(_GEOMETRY_CACHE) >= 8:
            _GEOMETRY_CACHE.pop(next(iter(_GEOMETRY_CACHE)))
        hit = _GEOMETRY_CACHE[key] = (build(), arrays)
    return hit[0]


def contact_geometry(character: Character):
    """The character's :class:`.contact_features.ContactGeometry` (None without a mesh), cached."""
    if not character.has_mesh:
        return None
    from ..core import contact_features

    return _cached_geometry("contact", character, lambda: contact_features.geometry(
        character.offsets, character.vertices, character.weights))


def upper_arm_geometry(character: Character):
    """The character's upper-arm samples (:func:`..core.arm_samples.upper_arm_geometry`; None
    without a mesh), cached like its contact geometry."""
    geo = contact_geometry(character)
    if geo is None:
        return None
    from ..core.arm_samples import upper_arm_geometry as build

    return _cached_geometry("upper", character, lambda: build(geo, character.vertices, character.weights))


class ContactInputs:
    """The contact features of one retargeting call, computed only if a network asks for them:
    the target's regions under each chunk's q^γ, the source's hands under the source motion on
    the performer's body (``performer``: :func:`performer`; unknown without one)."""

    def __init__(self, motion: Motion, character: Character, q_source: np.ndarray,
                 performer: Character | None = None):
        self.motion, self.character, self.q_source = motion, character, q_source
        self.performer = performer
        self._source = None
        self.target_distances: dict[int, np.ndarray] = {}
        """The target regions' distances (T_chunk, 4) under each chunk's q^γ, by chunk start."""
        self._thread = None
        self._error: BaseException | None = None

    def prefetch(self) -> None:
        """Build both characters' geometry and the source's distances in a background thread,
        while the skeleton-aware module runs (numpy and torch release the GIL in their kernels);
        the first chunk's features wait for it."""
        import threading

        def work():
            try:
                contact_geometry(self.character)
                self._source_distances()
            except BaseException as exc:  # re-raised in the caller's thread by _wait
                self._error = exc

        self._thread = threading.Thread(target=work, name="r2et-contact-features", daemon=True)
        self._thread.start()

    def geometry(self):
        """The target's contact geometry (None without a mesh), once the prefetch is done."""
        self._wait()
        return contact_geometry(self.character)

    def _wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
            if self._error is not None:
                raise self._error

    def _source_distances(self):
        if self._source is None:
            geo = contact_geometry(self.performer) if self.performer is not None else None
            if geo is None:
                self._source = (None, 1.0)
            else:
                from ..core import contact_features

                self._source = (contact_features.region_distances(geo, self.q_source, contact_features.SOURCE_REGIONS)[0],
                                geo.height)
        return self._source

    def source_distances(self) -> np.ndarray | None:
        """(T, 2) the performer's hands' signed distances to its body (metres), None without a
        performer body."""
        self._wait()
        return self._source_distances()[0]

    def chunk(self, start: int) -> Callable[[np.ndarray], np.ndarray]:
        """The features function of the chunk that starts at frame ``start``."""
        def features(q_sem) -> np.ndarray:
            from ..core import contact_features

            self._wait()
            q = np.asarray(q_sem, dtype=np.float64)
            geo = contact_geometry(self.character)
            if geo is None:
                return contact_features.absent(q.shape[:2])
            td, tn = contact_features.region_distances(geo, q[0])
            self.target_distances[start] = td
            sd, sh = self._source_distances()
            sd = None if sd is None else sd[start:start + q.shape[1]]
            return contact_features.assemble(td, tn, geo.height, sd, sh)[None]

        return features


def check_skeleton(motion: Motion, character: Character, geo, q_copy: np.ndarray, q_sem: np.ndarray,
                   planted: np.ndarray | None, refine: bool = False, smoothing_frames: float = 0.0,
                   refine_weight: np.ndarray | None = None):
    """The do-no-harm check of the skeleton-aware module's output, between the two stages of the
    networks: each joint group's residual kept only where it lowers the semantic loss (legs and
    root Copy where a foot is planted, :func:`.residual_checks.select_skeleton_residual`), with
    ``refine`` the arms turned nearer the performer's joint distances
    (:func:`..core.semantic_refine.refine_arms`, eased over ``smoothing_frames``, each arm by
    ``refine_weight`` (T, 2)), then no arm
    deeper in the body than Copy had it (:func:`.contact_guard.guard_shape` with Copy as the
    base). Returns (q^γ, choice, Copy's region distances or None, the arms' guard scale or
    None)."""
    from ..core.contact_guard import guard_shape

    q, choice = residual_checks.select_skeleton_residual(q_copy, q_sem, motion.offsets, character.offsets, planted)
    if refine and len(q):
        from ..core import semantic_refine

        q = semantic_refine.refine_arms(q, character.offsets,
                                        semantic_refine.performer_matrices(q_copy, motion.offsets),
                                        weight=refine_weight, smoothing_frames=smoothing_frames)[0]
    if geo is None:
        return q, choice, None, None
    from ..core import contact_features

    d_copy = contact_features.region_distances(geo, q_copy)[0]
    q, report = guard_shape(geo, q_copy, q, dist_sem=d_copy)
    return q, choice, d_copy, report.scale


def smooth_residual(base: np.ndarray, q: np.ndarray, sigma_frames: float) -> np.ndarray:
    """base · smooth(base⁻¹ q): smooth what a network ADDS over time, not the motion. The residual
    (composed on the right, as the networks apply it) is smoothed with a Gaussian of
    ``sigma_frames``; the frame-to-frame detail of ``base`` is kept exactly. :func:`retarget`
    smooths Δ_s = q_in⁻¹ q^γ before the shape stage runs and Δ_g = (q^γ)⁻¹ q^{γ+φ} after."""
    d = temporal.smooth_rotations(Q.multiply(Q.inverse(base), q), sigma_frames)
    return Q.normalize(Q.multiply(base, d))


def retarget(method, motion: Motion, character: Character, networks: Networks, phi_mean: np.ndarray,
             progress: Callable[[int, int], None] | None = None, contact_features: bool = False,
             **info) -> RetargetResult:
    """Run the ``networks`` over the motion in chunks of ``method.chunk_frames`` and assemble the
    result with ``method``'s settings (strength, joint_weights, joint_modes, source_shape, name,
    smoothing_s, checks, contact_step, guard). ``contact_features``: the networks use them
    (their geometry is then prepared in parallel).

    Everything the networks and the checks see is in the body-normalised form of
    :mod:`.canonical` (no world place, no units, no facing yaw); the result's rotations apply to
    the original character as they are, and its root trajectory is Copy's, from the originals.
    Order: ΔF_s on all frames → its residual smoothed → the skeleton check → ΔF_g and F_w on the
    checked q^γ → their residual and gate smoothed → the shape check (with the push-out, the arms
    keep no shape residual) → the contact step → the contact guard (with
    ``method.contact_transfer``: no contact step; the performer's self-contacts carried onto q^γ
    and q^{γ+φ} after the guard, :mod:`.contact_transfer`) → with the checks and the push-out,
    the arms of q^{γ+φ} taken out of the body (:mod:`.push_out`) → the blend → with the checks,
    the performer's planted feet held in place in both (:mod:`.foot_plant`). With the push-out
    the contact step comes after the guard: the guard checks the networks' correction, and the
    push-out, not the guard, takes out a forearm that the step's hand on the body brings in
    (the guard undid such steps: ``docs/training.md``)."""
    from ..core import contact_features as CF
    from ..core.root_motion import scaled_root_trajectory

    original_motion, original_character = motion, character
    motion, character = canonical.motion(motion), canonical.character(character)
    phi_a, phi_b = shapes(motion, character, method.source_shape, phi_mean)

    def single(x):  # float32 inputs, as the networks were trained
        return np.asarray(x, dtype=np.float32)[None]

    g_a, g_b, p_a, p_b = single(motion.offsets), single(character.offsets), single(phi_a), single(phi_b)
    # The networks were trained on root rotations relative to the facing frame: remove the
    # facing's yaw here and put it back on the outputs (Δq compose on the right).
    q_copy, yaw = facing_relative(motion.rotations, motion.root_positions, motion.offsets)
    q_in = q_copy.astype(np.float32)
    t_all = motion.num_frames
    step = max(1, int(method.chunk_frames))
    chunks = [slice(s, min(s + step, t_all)) for s in range(0, t_all, step)]
    progress = progress or getattr(method, "progress", None)  # (frames done, frames); may raise to stop
    performer_char, performer_kind = performer(motion, character, bool(getattr(method, "fit_performer", True)))
    contact = ContactInputs(motion, character, q_copy, performer_char)
    if contact_features and t_all:
        contact.prefetch()
    sigma = float(getattr(method, "smoothing_s", 0.0) or 0.0) * float(motion.fps)
    smooth = sigma > 0 and t_all > 2

    # ΔF_s, then the skeleton check on the whole clip (so that chunking cannot change it)
    sem = []
    for sl in chunks:
        sem.append(np.asarray(networks.skeleton(q_in[None, sl], g_a, g_b)[0], dtype=np.float64))
        if progress is not None:
            progress(sl.stop // 2, t_all)
    q_sem = Q.normalize(np.concatenate(sem)) if sem else np.zeros((0, NUM_JOINTS, 4))
    if smooth:
        q_sem = smooth_residual(q_copy, q_sem, sigma)
    checks = bool(getattr(method, "checks", True)) and t_all > 0
    planted = residual_checks.planted_feet(motion.positions(), motion.fps) if checks else None
    geo = contact.geometry() if t_all else None
    dist_copy = choice = copy_guard = None
    performer_claps = None   # where the performer's hands touch each other (T,), when it has a body
    if performer_char is not None and t_all:
        from ..core import contact_transfer, self_contacts

        performer_claps = self_contacts.clap_weight(contact_geometry(performer_char), q_copy,
                                                    smoothing_frames=contact_transfer.SMOOTHING_S * float(motion.fps))
    if checks:
        from ..core import semantic_refine as SR

        refine = bool(getattr(method, "semantic_refine", True))
        q_sem, choice, dist_copy, copy_guard = check_skeleton(
            motion, character, geo, q_copy, q_sem, planted, refine=refine,
            smoothing_frames=SR.SMOOTHING_S * float(motion.fps),
            refine_weight=SR.untouched_weight(contact.source_distances(), performer_claps,
                                              fitted=performer_kind not in (None, "mesh")) if refine else None)

    # ΔF_g and F_w on the checked q^γ
    q_sem32 = q_sem.astype(np.float32)
    parts: dict[str, list[np.ndarray]] = {"q_shape": [], "w": []}
    for sl in chunks:
        for key, value in zip(parts, networks.shape(q_sem32[None, sl], g_b, p_a, p_b, contact.chunk(sl.start))):
            parts[key].append(np.asarray(value[0], dtype=np.float64))
        if progress is not None:
            progress((t_all + sl.stop) // 2, t_all)
    q_shape = Q.normalize(np.concatenate(parts["q_shape"])) if chunks else np.zeros((0, NUM_JOINTS, 4))
    w = np.concatenate(parts["w"]) if chunks else np.zeros((0, NUM_JOINTS))
    if smooth:
        q_shape = smooth_residual(q_sem, q_shape, sigma)
        w = np.clip(temporal.smooth(w, sigma), 0.0, 1.0)

    source_dist = contact.source_distances() if t_all else None
    dist_sem = None
    if geo is not None:
        # q^γ's distances as the limb networks saw them (before the smoothing of their own
        # residual); measured anew for networks without contact features
        known = [contact.target_distances.get(sl.start) for sl in chunks]
        dist_sem = np.concatenate(known) if known and all(d is not None for d in known) \
            else CF.region_distances(geo, q_sem)[0]
    pushing = checks and geo is not None and bool(getattr(method, "push_out", False))
    if checks:
        far = np.full((t_all, len(CF.REGIONS)), np.inf)
        reason = residual_checks.shape_reason(far if dist_copy is None else dist_copy,
                                              far if dist_sem is None else dist_sem, source_dist, planted,
                                              arms=not pushing)
        q_shape = residual_checks.scale_residual(q_sem, q_shape, reason)
        if not pushing:   # with the push-out no arm keeps a shape residual to scale down
            q_shape, _share = residual_checks.minimal_shape(geo, q_sem, q_shape, source_dist=source_dist)
    clap_weight = None
    if pushing and not getattr(method, "contact_transfer", False) and performer_char is not None \
            and bool(getattr(method, "carry_claps", True)):
        # the performer's claps: where its hands touch each other, the push-out's hands are moved
        # as one (below), from where they were before the contact step
        clap_weight = performer_claps
    step_weight = found = None
    before_arms = q_shape   # the arms before the contact corrections (claps are held from here)
    stepping = getattr(method, "contact_step", False) and geo is not None and source_dist is not None
    if getattr(method, "contact_transfer", False) and geo is not None:   # the performer's contacts, carried below
        from ..core import contact_transfer, self_contacts

        found = self_contacts.find(contact_geometry(performer_char) if performer_char is not None else None, q_copy,
                                   smoothing_frames=contact_transfer.SMOOTHING_S * float(motion.fps))
        stepping = False
    elif stepping and not pushing:   # before the guard, which checks it with the networks' correction
        from ..core.contact_step import contact_step

        q_shape, step_report = contact_step(geo, q_shape, source_dist, claps=clap_weight)
        step_weight = step_report.weight
    guard_scale = None
    if getattr(method, "guard", False) and geo is not None:
        from ..core.contact_guard import guard_shape

        # the shape correction takes no arm deeper than q^γ had it nor, with the checks, Copy
        ref = dist_sem if dist_copy is None else np.maximum(dist_sem, dist_copy)
        q_shape, report = guard_shape(geo, q_sem, q_shape, dist_sem=ref,
                                      tolerance=method.guard_tolerance, rest=method.guard_rest)
        guard_scale = report.scale
    if found is not None:   # after the guard (it checks the networks only), in q^γ too: every blend keeps them
        from ..core.contact_transfer import carry

        q_sem, q_shape, transfer_report = carry(geo, q_sem, q_shape, found)
        step_weight = transfer_report.weight
    if stepping and pushing:   # after the guard: the push-out takes out what the step brings in
        from ..core.contact_step import contact_step

        q_shape, step_report = contact_step(geo, q_shape, source_dist, claps=clap_weight)
        step_weight = step_report.weight
    push_report = None
    if pushing:   # last of the arms' corrections: no hand or forearm left inside the body
        from ..core import push_out as PO

        upper = upper_arm_geometry(character) if bool(getattr(method, "push_upper_arms", True)) else None
        # the upper arms: no deeper in the body's side than Copy had them (PO.UPPER_SHARE of its depth)
        upper_ref = None if upper is None else CF.point_distances(upper, q_copy)[0]
        q_shape, push_report = PO.push_out(geo, q_shape, margin=method.push_margin,
                                           smoothing_frames=PO.SMOOTHING_S * float(motion.fps), upper=upper,
                                           upper_reference=upper_ref, upper_share=PO.UPPER_SHARE,
                                           keep_hands=PO.KEEP_HANDS,
                                           together=clap_weight, hold_weight=PO.HOLD_WEIGHT)
        if clap_weight is not None:
            # the held hands as far apart as the performer's (its wrists' offset, in its root
            # frame, scaled to the target)
            gap = PO.wrist_gap(q_copy, motion.offsets) * (character.height / motion.height)
            # and where the clasped hands also touch the performer's body, on the target's
            touch = None
            if source_dist is not None and getattr(method, "contact_step", False):
                from ..core.contact_step import contact_weight

                touch = contact_weight(np.asarray(source_dist, dtype=np.float64)).max(axis=-1)
            q_shape = PO.hold_together(before_arms, q_shape, geo.offsets, clap_weight,
                                       smoothing_frames=PO.SMOOTHING_S * float(motion.fps), geo=geo, gap=gap,
                                       touch=touch)
    q_sem = with_facing(q_sem, yaw)
    q_shape = with_facing(q_shape, yaw)
    rotations = blend_numpy(q_sem, q_shape, w, method.strength, method.joint_weights, method.joint_modes)
    plant_weight = None
    if planted is not None and getattr(method, "foot_plant", True):
        # last: the performer's planted feet held in place, in both intermediates (every blend keeps it)
        from ..core.foot_plant import plant_feet

        root = scaled_root_trajectory(motion, character, character.height / motion.height)
        (q_sem, q_shape), plant = plant_feet([q_sem, q_shape], character.offsets, root, planted, motion.fps,
                                             reference=rotations)
        rotations = blend_numpy(q_sem, q_shape, w, method.strength, method.joint_weights, method.joint_modes)
        plant_weight = plant.weight
    scale = original_character.height / original_motion.height
    return RetargetResult(
        method=method.name,
        rotations=rotations,
        root_positions=scaled_root_trajectory(original_motion, original_character, scale),
        fps=original_motion.fps,
        extra_rotations={k: v.copy() for k, v in original_motion.extra_rotations.items()},
        info={"root_scale": scale, "q_copy": original_motion.rotations.copy(), "q_sem": q_sem, "q_shape": q_shape,
              "w": w, "smoothing_s": float(getattr(method, "smoothing_s", 0.0) or 0.0), "strength": method.strength,
              "joint_weights": method.joint_weights, "joint_modes": method.joint_modes, "phi_A": phi_a,
              "phi_B": phi_b, "guard_scale": guard_scale, "contact_step": step_weight,
              "skeleton_scale": None if choice is None else choice.scale, "copy_guard_scale": copy_guard,
              "planted": planted, "foot_plant": plant_weight,
              "push_out": None if push_report is None else push_report.pushed, "performer_body": performer_kind,
              "claps": clap_weight,
              **info},
    )
