"""The fitted performer body (core.performer_body): a template body moved onto a skeleton by
its bones, so that a performer without a mesh (a BVH motion) has contacts to find."""
from __future__ import annotations

import numpy as np
import pytest

from r2et_blender.core import contact_features as CF
from r2et_blender.core import kinematics, skeleton
from r2et_blender.core import performer_body as PB
from r2et_blender.core.errors import R2ETError
from r2et_blender.core.types import Motion
from r2et_blender.paths import REPO_ROOT
from r2et_blender.r2et import inference as r2et_inference
from test_contact_guard import pose
from test_contact_step import HOVER, _Settings, fixed_networks, hand_distance

J = skeleton.JOINT_INDEX
TEMPLATES_FILE = REPO_ROOT / "models" / "performer_bodies.npz"
TOUCH_MAN = 0.7   # forearm fold (radians) of test_contact_guard.pose that rests the left hand on the average man


@pytest.fixture(scope="module")
def templates():
    if not TEMPLATES_FILE.is_file():
        pytest.skip("models/performer_bodies.npz is not there")
    return PB.load_templates(TEMPLATES_FILE)


def dominant(template, joint: str) -> np.ndarray:
    return np.argmax(template.weights, axis=1) == J[joint]


def test_the_shipped_templates_are_the_average_bodies(templates):
    assert [t.name for t in templates] == ["average_man", "average_woman"]
    for t in templates:
        assert t.vertices.shape[1] == 3 and t.weights.shape == (len(t.vertices), skeleton.NUM_JOINTS)
        assert np.allclose(t.weights.sum(axis=1), 1.0) and 1.3 < t.height < 1.8


def test_its_own_skeleton_gives_the_template_back(templates):
    for t in templates:
        assert np.abs(PB.fit(t, t.offsets) - t.vertices).max() < 1e-9


def test_a_moved_or_scaled_skeleton_moves_or_scales_the_body(templates):
    t = templates[0]
    for s in (0.01, 0.7, 100.0):
        assert np.allclose(PB.fit(t, t.offsets * s), t.vertices * s, atol=1e-9 * s)
    moved = t.offsets.copy()
    moved[0] += [5.0, -2.0, 1e4]
    assert np.allclose(PB.fit(t, moved), t.vertices + [5.0, -2.0, 1e4], atol=1e-6)


def test_a_longer_forearm_carries_the_hand_and_leaves_the_torso(templates):
    t = templates[0]
    longer = t.offsets.copy()
    longer[J["LeftHand"]] *= 1.25   # the forearm bone, 25 % longer
    fitted = PB.fit(t, longer)
    moved = np.linalg.norm(fitted - t.vertices, axis=1)
    shift = np.linalg.norm(0.25 * t.offsets[J["LeftHand"]])
    hand = dominant(t, "LeftHand")
    assert np.allclose(fitted[hand] - t.vertices[hand], 0.25 * t.offsets[J["LeftHand"]], atol=0.1 * shift)
    for joint in ("Spine1", "Head", "RightHand", "RightForeArm"):   # (the height, and so the girth, barely change)
        assert moved[dominant(t, joint)].max() < 1e-3, joint
    forearm = fitted[dominant(t, "LeftForeArm")]   # stretched along the bone, between elbow and wrist
    rest = kinematics.rest_positions(longer)
    axis = rest[J["LeftHand"]] - rest[J["LeftForeArm"]]
    along = (forearm - rest[J["LeftForeArm"]]) @ axis / (axis @ axis)
    assert along.min() > -0.1 and along.max() < 1.1


def test_fitted_to_the_other_average_body_it_lands_near_its_surface(templates):
    """Both templates have one topology: the man fitted to the woman's skeleton is compared
    vertex by vertex with the woman (a body fitted from bone lengths only, no surface seen)."""
    man, woman = templates
    err = np.linalg.norm(PB.fit(man, woman.offsets) - woman.vertices, axis=1)
    before = np.linalg.norm(man.vertices - woman.vertices, axis=1)
    assert np.median(err) < 0.02 and np.median(err) < 0.25 * np.median(before)


def test_the_nearest_template_is_chosen(templates):
    man, woman = templates
    assert PB.choose(templates, woman.offsets * 3.0).name == "average_woman"
    assert PB.choose(templates, man.offsets * 0.01).name == "average_man"
    ch, name = PB.fitted_performer(templates, woman.offsets)
    assert name == "average_woman" and ch.has_mesh and len(ch.faces) == 0
    with pytest.raises(R2ETError):
        PB.choose([], woman.offsets)


def test_templates_file_round_trip_and_bad_files(templates, tmp_path):
    path = PB.save_templates(templates, tmp_path / "t.npz")
    again = PB.load_templates(path)
    for a, b in zip(templates, again):
        assert a.name == b.name and np.allclose(a.vertices, b.vertices) and np.allclose(a.weights, b.weights, atol=1e-3)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a file")
    with pytest.raises(R2ETError, match="no performer body file"):
        PB.load_templates(bad)


def test_summary_for_the_user():
    assert PB.summary(None) == "" and PB.summary("mesh") == ""
    assert PB.summary("fitted average_man") == "performer body fitted to the skeleton (average man template)"


def test_a_bvh_performer_touching_its_fitted_body_gets_the_contact_step(templates, broad_character):
    """Through :func:`r2et_inference.retarget`: a skeleton-only performer (the average man's
    skeleton, no mesh) rests its left hand on its belly; the body fitted to its skeleton sees
    the contact and the target's hand is stepped onto the target's body; without the fit
    nothing is known and nothing moves."""
    man = templates[0]
    geo_man = CF.geometry(man.offsets, man.vertices, man.weights)
    q = pose(20, left_fold=TOUCH_MAN)
    assert abs(hand_distance(geo_man, q)[0, 0]) < 0.01 and hand_distance(geo_man, q)[0, 1] > 0.1
    target = broad_character.character()
    motion = Motion(name="bvh", rotations=q, root_positions=np.tile(man.offsets[0], (20, 1)), fps=30.0,
                    offsets=man.offsets)
    forward = fixed_networks(pose(1, left_fold=HOVER)[0].astype(np.float32))
    phi = np.zeros((skeleton.NUM_JOINTS, 3))
    geo = CF.geometry(target.offsets, target.vertices, target.weights)
    fitted = r2et_inference.retarget(_Settings(True), motion, target, forward, phi)
    assert fitted.info["performer_body"] == "fitted average_man"
    assert np.allclose(fitted.info["contact_step"][:, 0], 1.0) and (fitted.info["contact_step"][:, 1] == 0).all()
    assert (np.abs(hand_distance(geo, fitted.rotations)[:, 0]) < 0.01).all()
    unfitted = r2et_inference.retarget(_Settings(True, fit_performer=False), motion, target, forward, phi)
    assert unfitted.info["performer_body"] is None and unfitted.info["contact_step"] is None
    assert (hand_distance(geo, unfitted.rotations)[:, 0] > 0.05).all()
