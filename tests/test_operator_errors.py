"""Error paths of the installed ``r2et.retarget`` operator.

Every refusal is one line reported through ``self.report({'ERROR'}, ...)`` with ``{'CANCELLED'}``
returned, and the scene is left exactly as it was (same objects, same actions, same action
assignments, nothing new in ``bpy.data.actions``).

In the ``bpy`` module an operator whose reports hold an ERROR raises ``RuntimeError("Error: MSG")``
from ``bpy.ops`` (the return value is then not seen), so each case is checked three times: through
``bpy.ops.r2et.retarget`` (the message), by calling the installed operator's ``execute`` with a
stand-in ``self`` that records its reports (the return value and the report type), and through the
modal run the UI starts (``invoke``: the operator module's ``start_modal`` and ``modal_step`` driven
with stand-in timer events), which must give the same one line.
"""
from __future__ import annotations

import importlib
import types

import pytest

import rigs


@pytest.fixture
def scene(installed_extension, empty_scene):
    return empty_scene


@pytest.fixture
def op_class(installed_extension):
    return importlib.import_module(installed_extension.__name__ + ".blender.operators.retarget").R2ET_OT_retarget


def _modal_error(op_class, source, target, method):
    """The one-line ERROR of the modal run (start + timer events), or None when it succeeds."""
    import bpy

    module = importlib.import_module(op_class.__module__)
    reports = []
    op = types.SimpleNamespace(source=source, target=target, method=method,
                               report=lambda kind, msg: reports.append((set(kind), msg)))
    try:
        module.start_modal(op, bpy.context)
    except module.R2ETError as exc:
        return str(exc)
    timer = types.SimpleNamespace(type="TIMER", value="NOTHING")
    for _ in range(100_000):
        result = module.modal_step(op, bpy.context, timer)
        if result != {"RUNNING_MODAL"}:
            break
    assert op._r2et_run.ui.timer is None, "the modal run left its timer"
    if result == {"FINISHED"}:
        return None
    assert result == {"CANCELLED"}, result
    assert len(reports) == 1 and reports[0][0] == {"ERROR"}, reports
    return reports[0][1]


# --- helpers ----------------------------------------------------------------------------------


def _animate(arm, frames=(1, 9)):
    """A tiny action on ``arm`` (keyframe_insert on the hips' rotation)."""
    import bpy

    pb = arm.pose.bones[0]
    pb.rotation_mode = "QUATERNION"
    for i, f in enumerate(frames):
        pb.rotation_quaternion = (1.0, 0.1 * i, 0.0, 0.0)
        pb.keyframe_insert("rotation_quaternion", frame=f)
    pb.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    return arm.animation_data.action


def _source():
    src, _ = rigs.build_character("mixamo", "T", name="Src", with_mesh=False, location=(-1.5, 0, 0))
    _animate(src)
    return src


def _target(**kw):
    kw.setdefault("name", "Tgt")
    return rigs.build_character("mixamo", "T", **kw)


def _snapshot():
    import bpy

    objects = {}
    for ob in bpy.data.objects:
        ad = ob.animation_data
        objects[ob.name] = (
            ob.type,
            ob.data.name if ob.data is not None else None,
            ad is not None,
            ad.action.name if ad is not None and ad.action is not None else None,
            ad.action_slot.identifier if ad is not None and ad.action_slot is not None else None,
            tuple(round(c, 6) for c in ob.matrix_world.col[3]),
        )
    actions = {a.name: (a.use_fake_user, tuple(a.frame_range)) for a in bpy.data.actions}
    scene = bpy.context.scene
    return {
        "objects": objects,
        "actions": actions,
        "frame": scene.frame_current,
        "last_report": scene.r2et.last_report,
        "scene_objects": sorted(ob.name for ob in scene.objects),
    }


def _expect_error(op_class, *, source="", target="", method="", contains=()):
    """Run the operator both ways; return the one-line message."""
    import bpy

    before = _snapshot()
    with pytest.raises(RuntimeError) as exc_info:
        bpy.ops.r2et.retarget(source=source, target=target, method=method)
    text = str(exc_info.value).strip()
    assert text.startswith("Error: "), text
    message = text[len("Error: "):]
    assert message and "\n" not in message, f"not one line: {text!r}"
    assert "Traceback" not in message, message
    assert _snapshot() == before, "the scene changed after a refused retarget"

    reports = []
    fake_self = types.SimpleNamespace(source=source, target=target, method=method,
                                      report=lambda kind, msg: reports.append((set(kind), msg)))
    result = op_class.execute(fake_self, bpy.context)
    assert result == {"CANCELLED"}, result
    assert reports == [({"ERROR"}, message)], reports
    assert _snapshot() == before, "the scene changed after a refused retarget"

    assert _modal_error(op_class, source, target, method) == message
    assert _snapshot() == before, "the scene changed after a refused modal retarget"

    for part in contains:
        assert part in message, f"{part!r} not in {message!r}"
    return message


def _choose(source, target, method="copy"):
    import bpy

    settings = bpy.context.scene.r2et
    settings.source = source
    settings.target = target
    settings.method = method


# --- control: the same set-up succeeds ------------------------------------------------------------


def test_control_case_succeeds(scene):
    import bpy

    src = _source()
    tgt, _mesh = _target()
    _choose(src, tgt)
    n_actions = len(bpy.data.actions)
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert len(bpy.data.actions) == n_actions + 1
    assert tgt.animation_data.action.name == f"{src.animation_data.action.name} → Tgt"


# --- error paths ----------------------------------------------------------------------------------


def test_nothing_chosen(scene, op_class):
    _expect_error(op_class, contains=("Choose a source and a target",))


def test_nothing_chosen_with_armatures_in_scene(scene, op_class):
    import bpy

    _source()
    _target()
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    bpy.context.view_layer.objects.active = None
    _expect_error(op_class, contains=("Choose a source and a target",))


def test_unknown_object_name(scene, op_class):
    tgt, _ = _target()
    _expect_error(op_class, source="NoSuchRig", target=tgt.name, contains=("NoSuchRig",))


def test_source_without_action(scene, op_class):
    src, _ = rigs.build_character("mixamo", "T", name="Still", with_mesh=False)
    tgt, _ = _target()
    _choose(src, tgt)
    _expect_error(op_class, contains=("Still", "no action"))


def test_source_is_a_mesh(scene, op_class):
    src = _source()
    tgt, mesh = _target()
    _choose(src, tgt)
    _expect_error(op_class, source=mesh.name, contains=(mesh.name, "not an armature"))


def test_target_is_not_a_humanoid(scene, op_class):
    import bpy

    src = _source()
    arm_data = bpy.data.armatures.new("Chain")
    chain = bpy.data.objects.new("Chain", arm_data)
    bpy.context.scene.collection.objects.link(chain)
    bpy.context.view_layer.objects.active = chain
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(3):
        eb = arm_data.edit_bones.new(f"Bone{i}")
        eb.head, eb.tail = (0, 0, i * 0.5), (0, 0, (i + 1) * 0.5)
        eb.parent = parent
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    _choose(src, chain)
    _expect_error(op_class, contains=("Chain",))


def test_target_missing_required_joints(scene, op_class):
    import bpy

    src = _source()
    tgt, _mesh = _target()
    bpy.context.view_layer.objects.active = tgt
    bpy.ops.object.mode_set(mode="EDIT")
    for name in ("LeftForeArm", "RightForeArm"):
        tgt.data.edit_bones.remove(tgt.data.edit_bones[name])
    bpy.ops.object.mode_set(mode="OBJECT")
    _choose(src, tgt)
    _expect_error(op_class, contains=("Tgt", "LeftForeArm", "RightForeArm"))


def test_target_zero_rest_and_pose_not_standing(scene, op_class):
    src = _source()
    tgt, _ = rigs.build_character("mixamo", "zero", name="Stick", with_mesh=False)
    _choose(src, tgt)
    _expect_error(op_class, contains=("Stick",))


def test_target_mesh_without_skin_weights(scene, op_class):
    src = _source()
    tgt, mesh = _target()
    mesh.vertex_groups.clear()
    _choose(src, tgt)
    _expect_error(op_class, contains=(mesh.name, "skin weights"))


def test_target_linked_from_library(scene, op_class, tmp_path):
    import bpy

    rig, mesh = rigs.build_character("mixamo", "T", name="LibRig")
    lib_path = tmp_path / "lib.blend"
    bpy.data.libraries.write(str(lib_path), {rig, mesh}, fake_user=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    src = _source()
    with bpy.data.libraries.load(str(lib_path), link=True) as (data_from, data_to):
        data_to.objects = [n for n in data_from.objects if n in ("LibRig", "LibRig_body")]
    for ob in data_to.objects:
        bpy.context.scene.collection.objects.link(ob)
    linked = next(ob for ob in data_to.objects if ob.type == "ARMATURE")
    assert linked.library is not None and linked.name == "LibRig"
    _choose(src, linked)
    _expect_error(op_class, contains=("LibRig", "library"))


def test_unknown_method(scene, op_class):
    src = _source()
    tgt, _ = _target()
    _choose(src, tgt)
    _expect_error(op_class, method="no_such_method", contains=("no_such_method", "copy"))


def test_source_and_target_are_the_same(scene, op_class):
    src = _source()
    _choose(src, src)
    _expect_error(op_class, contains=("Src", "same"))


def test_only_source_chosen_and_active(scene, op_class):
    """The selection fallback must not turn the chosen source into its own target."""
    import bpy

    src = _source()
    bpy.context.scene.r2et.source = src
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    src.select_set(True)
    bpy.context.view_layer.objects.active = src
    _expect_error(op_class, contains=("Choose a source and a target",))


def test_source_is_not_a_humanoid(scene, op_class):
    """An animated armature whose bones map to no humanoid (names or hierarchy)."""
    import bpy

    arm_data = bpy.data.armatures.new("Crane")
    crane = bpy.data.objects.new("Crane", arm_data)
    bpy.context.scene.collection.objects.link(crane)
    bpy.context.view_layer.objects.active = crane
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for i in range(4):
        eb = arm_data.edit_bones.new(f"Segment{i}")
        eb.head, eb.tail = (0, 0, i * 0.5), (0, 0, (i + 1) * 0.5)
        eb.parent = parent
        parent = eb
    bpy.ops.object.mode_set(mode="OBJECT")
    _animate(crane)
    tgt, _mesh = _target()
    _choose(crane, tgt)
    _expect_error(op_class, contains=("Crane",))


def test_action_longer_than_max_frames(scene, op_class, installed_extension):
    """Keys at frames 1 and 100,002: refused from the action's frame range, before any frame is
    sampled (so the test is quick)."""
    scene_reader = importlib.import_module(installed_extension.__name__ + ".blender.scene_reader")
    src, _ = rigs.build_character("mixamo", "T", name="Long", with_mesh=False, location=(-1.5, 0, 0))
    _animate(src, frames=(1, scene_reader.MAX_FRAMES + 2))
    tgt, _mesh = _target()
    _choose(src, tgt)
    message = _expect_error(op_class, contains=("100002 frames", f"at most {scene_reader.MAX_FRAMES}"))
    assert message.startswith("The action is")


def test_linked_source_is_read(scene, op_class, tmp_path):
    """A source linked from a library (its action linked too) is only read: that works."""
    import bpy

    rig, _ = rigs.build_character("mixamo", "T", name="LibSrc", with_mesh=False)
    action = _animate(rig)
    action.use_fake_user = True
    lib_path = tmp_path / "lib.blend"
    bpy.data.libraries.write(str(lib_path), {rig, action}, fake_user=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(str(lib_path), link=True) as (data_from, data_to):
        data_to.objects = ["LibSrc"]
    linked = data_to.objects[0]
    bpy.context.scene.collection.objects.link(linked)
    assert linked.library is not None and linked.animation_data.action is not None
    tgt, _mesh = _target()
    _choose(linked, tgt)
    assert bpy.ops.r2et.retarget() == {"FINISHED"}
    assert tgt.animation_data.action.name.endswith("→ Tgt")
