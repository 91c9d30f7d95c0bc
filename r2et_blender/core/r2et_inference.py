"""What both R²ET backends (torch: :mod:`.model`, numpy: :mod:`.numpy_model`) do around the
networks: pick φ_A / φ_B, put the motion in the networks' input form (root relative to the
facing frame), run the networks over frames in chunks, and turn their outputs into a
:class:`RetargetResult` (facing yaw restored, blended, Copy's root trajectory, intermediates kept
in ``info`` for re-blending). torch-free.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from . import quaternion as Q
from . import skeleton, temporal
from .blend import blend_coefficients, blend_numpy
from .root_motion import facing_relative, with_facing
from .types import Character, Motion, RetargetResult

NUM_JOINTS = skeleton.NUM_JOINTS
DEFAULT_SMOOTHING_S = 0.05
"""σ (seconds) of the Gaussian that smooths the networks' residuals and gate over time
(:func:`smooth_residuals`; 1.5 frames at 30 fps); 0 turns it off."""
Forward = Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray]]
"""(q (1,T,22,4), γ_A, γ_B, φ_A, φ_B as (1,22,3) float32, contact) → (q_sem, q_shape, w) of that
chunk; ``contact`` maps the chunk's q^γ (1,T,22,4) to its contact features (see
:class:`ContactInputs`)."""


class InferenceSettings:
    """What both R²ET methods hold besides their networks: the blend (strength k, per-joint user
    weights and modes), φ_A for motions without a performer body, the chunk size, the
    residual smoothing (seconds), whether the contact step (:mod:`.contact_step`) rests touching
    hands on the body and whether the contact guard (:mod:`.contact_guard`) checks the shape
    correction."""

    def _set_inference(self, strength: float, joint_weights, joint_modes, source_shape, chunk_frames: int,
                       smoothing_s: float, meta: dict, guard: bool = True, contact_step: bool = True) -> None:
        from .contact_guard import DEFAULT_REST_M, DEFAULT_TOLERANCE_M

        self.strength = float(strength)
        self.guard = bool(guard)
        self.contact_step = bool(contact_step)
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
    from .body import shape_descriptor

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


def contact_geometry(character: Character):
    """The character's :class:`.contact_features.ContactGeometry` (None without a mesh), cached
    for the last few characters, keyed by the identity of its arrays (the cache holds them, so an
    identity cannot be reused by other arrays while its entry lives)."""
    if not character.has_mesh:
        return None
    from . import contact_features

    arrays = (character.vertices, character.weights, character.offsets)
    key = tuple(id(a) for a in arrays)
    hit = _GEOMETRY_CACHE.get(key)
    if hit is None:
        geo = contact_features.geometry(character.offsets, character.vertices, character.weights)
        if len(_GEOMETRY_CACHE) >= 8:
            _GEOMETRY_CACHE.pop(next(iter(_GEOMETRY_CACHE)))
        hit = _GEOMETRY_CACHE[key] = (geo, arrays)
    return hit[0]


class ContactInputs:
    """The contact features of one retargeting call, computed only if a network asks for them:
    the target's regions under each chunk's q^γ, the source's hands under the source motion on
    the performer's body (``motion.source``; unknown without its mesh)."""

    def __init__(self, motion: Motion, character: Character, q_source: np.ndarray):
        self.motion, self.character, self.q_source = motion, character, q_source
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

    def _wait(self) -> None:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
            if self._error is not None:
                raise self._error

    def _source_distances(self):
        if self._source is None:
            src = self.motion.source
            geo = contact_geometry(src) if src is not None else None
            if geo is None:
                self._source = (None, 1.0)
            else:
                from . import contact_features

                self._source = (contact_features.region_distances(geo, self.q_source, contact_features.SOURCE_REGIONS)[0],
                                geo.height)
        return self._source

    def source_distances(self) -> np.ndarray | None:
        """(T, 2) the performer's hands' signed distances to its body (metres), None without a
        performer mesh."""
        self._wait()
        return self._source_distances()[0]

    def chunk(self, start: int) -> Callable[[np.ndarray], np.ndarray]:
        """The features function of the chunk that starts at frame ``start``."""
        def features(q_sem) -> np.ndarray:
            from . import contact_features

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


def smooth_residuals(q_in: np.ndarray, q_sem: np.ndarray, q_shape: np.ndarray, w: np.ndarray,
                     sigma_frames: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Smooth what the networks ADD over time, not the motion: the skeleton residual
    Δ_s = q_in⁻¹ q_sem, the shape residual Δ_g = q_sem⁻¹ q_shape (both composed on the right, as
    the networks apply them) and the gate w, each with a Gaussian of ``sigma_frames``; the
    source's own frame-to-frame detail in ``q_in`` is kept exactly. Returns (q_sem, q_shape, w)."""
    d_sem = temporal.smooth_rotations(Q.multiply(Q.inverse(q_in), q_sem), sigma_frames)
    d_shape = temporal.smooth_rotations(Q.multiply(Q.inverse(q_sem), q_shape), sigma_frames)
    q_sem_s = Q.normalize(Q.multiply(q_in, d_sem))
    q_shape_s = Q.normalize(Q.multiply(q_sem_s, d_shape))
    w_s = np.clip(temporal.smooth(w, sigma_frames), 0.0, 1.0)
    return q_sem_s, q_shape_s, w_s


def retarget(method, motion: Motion, character: Character, forward: Forward, phi_mean: np.ndarray,
             progress: Callable[[int, int], None] | None = None, contact_features: bool = False,
             **info) -> RetargetResult:
    """Run ``forward`` over the motion in chunks of ``method.chunk_frames`` and assemble the result
    with ``method``'s blend settings (strength, joint_weights, joint_modes, source_shape, name).
    ``contact_features``: the networks use them (their geometry is then prepared in parallel)."""
    from .methods import scaled_root_trajectory

    phi_a, phi_b = shapes(motion, character, method.source_shape, phi_mean)

    def single(x):  # float32 inputs, as the networks were trained
        return np.asarray(x, dtype=np.float32)[None]

    g_a, g_b, p_a, p_b = single(motion.offsets), single(character.offsets), single(phi_a), single(phi_b)
    # The networks were trained on root rotations relative to the facing frame: remove the
    # facing's yaw here and put it back on the outputs (Δq compose on the right).
    q_in, yaw = facing_relative(motion.rotations, motion.root_positions, motion.offsets)
    q_in = q_in.astype(np.float32)
    parts: dict[str, list[np.ndarray]] = {"q_sem": [], "q_shape": [], "w": []}
    step = max(1, int(method.chunk_frames))
    progress = progress or getattr(method, "progress", None)  # (frames done, frames); may raise to stop
    contact = ContactInputs(motion, character, q_in.astype(np.float64))
    if contact_features and motion.num_frames:
        contact.prefetch()
    for start in range(0, motion.num_frames, step):
        for key, value in zip(parts, forward(q_in[None, start:start + step], g_a, g_b, p_a, p_b,
                                             contact.chunk(start))):
            parts[key].append(np.asarray(value[0], dtype=np.float64))
        if progress is not None:
            progress(min(start + step, motion.num_frames), motion.num_frames)
    empty = {"q_sem": (0, NUM_JOINTS, 4), "q_shape": (0, NUM_JOINTS, 4), "w": (0, NUM_JOINTS)}
    res = {k: np.concatenate(v) if v else np.zeros(empty[k]) for k, v in parts.items()}
    # The networks run in float32: renormalise in float64 so the output is unit to 1e-12.
    q_sem = Q.normalize(res["q_sem"])
    q_shape = Q.normalize(res["q_shape"])
    w = res["w"]
    sigma = float(getattr(method, "smoothing_s", 0.0) or 0.0) * float(motion.fps)
    if sigma > 0 and motion.num_frames > 2:
        q_sem, q_shape, w = smooth_residuals(q_in.astype(np.float64), q_sem, q_shape, w, sigma)
    step_weight = None
    if getattr(method, "contact_step", False) and character.has_mesh and motion.num_frames:
        from .contact_step import contact_step

        source_dist = contact.source_distances()
        if source_dist is not None:
            q_shape, step_report = contact_step(contact_geometry(character), q_shape, source_dist)
            step_weight = step_report.weight
    guard_scale = None
    if getattr(method, "guard", False) and character.has_mesh and motion.num_frames:
        from .contact_guard import guard_shape

        # the reference depth is q^γ as the limb networks saw it: the features' distances (before
        # the residual smoothing, which moves q^γ by a fraction of the guard's tolerance); measured
        # anew for networks without contact features
        known = [contact.target_distances.get(s) for s in range(0, motion.num_frames, step)]
        dist_sem = None if any(d is None for d in known) else np.concatenate(known)
        q_shape, report = guard_shape(contact_geometry(character), q_sem, q_shape, dist_sem=dist_sem,
                                      tolerance=method.guard_tolerance, rest=method.guard_rest)
        guard_scale = report.scale
    q_sem = with_facing(q_sem, yaw)
    q_shape = with_facing(q_shape, yaw)
    rotations = blend_numpy(q_sem, q_shape, w, method.strength, method.joint_weights, method.joint_modes)
    scale = character.height / motion.height
    return RetargetResult(
        method=method.name,
        rotations=rotations,
        root_positions=scaled_root_trajectory(motion, character, scale),
        fps=motion.fps,
        extra_rotations={k: v.copy() for k, v in motion.extra_rotations.items()},
        info={"root_scale": scale, "q_copy": motion.rotations.copy(), "q_sem": q_sem, "q_shape": q_shape,
              "w": w, "smoothing_s": float(getattr(method, "smoothing_s", 0.0) or 0.0), "strength": method.strength, "joint_weights": method.joint_weights,
              "joint_modes": method.joint_modes, "phi_A": phi_a, "phi_B": phi_b, "guard_scale": guard_scale,
              "contact_step": step_weight,
              **info},
    )
