"""The drilled bone in tiles (the recording's 3D scene follows the drilling) and the tool in the scene."""

import numpy as np
import pytest
from view_helpers import write_session

pytest.importorskip("skimage")
pytest.importorskip("foxglove_schemas_protobuf")

from forcectl.io.scene import ANATOMY_TOPIC, TF_TOPIC, TOOL_TOPIC  # noqa: E402
from forcectl.view.carve import BoneCarver  # noqa: E402
from forcectl.view.drilled import DrilledBone  # noqa: E402
from forcectl.view.meshes import structure_meshes  # noqa: E402


def _messages(path, topic):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [(m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages(topics=[topic])]


def _area(vertices, faces):
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def test_tiles_make_the_whole_surface(phantom):
    bone = DrilledBone(phantom, 1e-3, tile_voxels=16)
    tiles = bone.meshes()
    whole = {m.name: m for m in structure_meshes(phantom, names=bone.names, step=1)}
    for name in bone.names:
        mine = [m for m in tiles if m.name.split("/")[0] == name]
        assert len(mine) > 4  # cut into tiles
        area = sum(_area(m.vertices, m.faces) for m in mine)
        assert area == pytest.approx(_area(whole[name].vertices, whole[name].faces), rel=1e-9)


def test_carving_matches_the_views_carver_and_remeshes_only_touched_tiles(phantom):
    lo, hi = phantom.bounds()
    c = (lo + hi) / 2
    tips = np.array([[c[0], c[1], hi[2] - 1e-3 - d] for d in np.linspace(0, 4e-3, 40)])
    force = np.full(40, 1.0)
    force[5] = 0.1  # below C: no carving on that tick
    drill = np.ones(40, dtype=bool)
    drill[7] = False
    bone = DrilledBone(phantom, 1e-3)
    carver = BoneCarver(phantom, 1e-3)
    assert bone.carve(tips, force, drill)
    carver.carve_all(tips, force, drill)
    assert bone.removed.any() and np.array_equal(bone.removed, carver.removed)
    assert not bone.carve(tips, force, drill)  # nothing left there to remove
    chunked = DrilledBone(phantom, 1e-3)  # chunk by chunk (burr centres met before are skipped): the same voxels
    for a in range(0, 40, 7):
        chunked.submit(tips[a : a + 7], force[a : a + 7], drill[a : a + 7])
    chunked.finish(0.0)
    assert np.array_equal(chunked.removed, carver.removed)
    assert bone.request(1.5)
    (t, meshes), *rest = bone.finish(2.0)
    assert t == 1.5 and not rest
    n_tiles = int(np.prod(bone._n_tiles))  # noqa: SLF001 - the test counts the tiles
    touched = {m.name.split("/")[1] for m in meshes}
    assert 0 < len(touched) < n_tiles / 10
    # the re-meshed tiles are the tiles of the whole structure meshed without the removed voxels
    whole = structure_meshes(phantom, removed=bone.removed, names=bone.names, step=1)
    fresh = {m.name: m for m in DrilledBone(phantom, 1e-3).meshes()}
    total = {m.name: m for m in fresh.values()}
    total.update({m.name: m for m in meshes})
    for w in whole:
        area = sum(_area(m.vertices, m.faces) for m in total.values() if m.name.startswith(w.name + "/"))
        assert area == pytest.approx(_area(w.vertices, w.faces), rel=1e-9)


def test_recording_scene_follows_the_drilling(tmp_path, phantom):
    import foxglove_schemas_protobuf.SceneUpdate_pb2 as su

    bone = DrilledBone(phantom, 1e-3)
    path = write_session(tmp_path / "s.mcap", phantom, n=1000, bone=bone, meshes=structure_meshes(phantom))
    anatomy = _messages(path, ANATOMY_TOPIC)
    assert len(anatomy) >= 2  # the start, then the drilled tiles
    first = su.SceneUpdate.FromString(anatomy[0][1])
    ids = {e.id for e in first.entities}
    assert any(i.startswith("anatomy/cortical_bone/") for i in ids) and "anatomy/facial_nerve" in ids
    updates = [su.SceneUpdate.FromString(d) for _, d in anatomy[1:]]
    changed = {e.id for u in updates for e in u.entities} | {d.id for u in updates for d in u.deletions}
    assert changed and changed <= ids | {i for i in changed if i.startswith("anatomy/")}
    assert all(i.split("/")[1] in ("cortical_bone", "trabecular_bone") for i in changed)  # bone only
    times = [t for t, _ in anatomy]
    assert times == sorted(times) and times[-1] > 0.4e9  # drilling starts at 0.4 s
    # the last surface has fewer triangles than the first in the tiles it changed
    before = {e.id: len(e.triangles[0].indices) for e in first.entities}
    after = {e.id: len(e.triangles[0].indices) for e in updates[-1].entities}
    assert any(after[i] != before.get(i) for i in after)


def test_tool_shaft_along_the_tool_axis(tmp_path, phantom):
    import foxglove_schemas_protobuf.FrameTransform_pb2 as ft
    import foxglove_schemas_protobuf.SceneUpdate_pb2 as su

    class Tilted:
        """A tool tilted 30 degrees about the base y axis by q_0 (the shape of RobotModel.tool_pose)."""

        def tool_pose(self, q):
            a = float(q[0])
            R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
            return np.zeros(3), R

    path = write_session(tmp_path / "s.mcap", phantom, n=200, robot=Tilted(), q=np.array([np.pi / 6, 0, 0]))
    tool = su.SceneUpdate.FromString(_messages(path, TOOL_TOPIC)[2][1])
    ent = tool.entities[0]
    assert ent.frame_id == "tool_tip" and len(ent.spheres) == 1 and len(ent.cylinders) == 1
    shaft = ent.cylinders[0]
    assert shaft.pose.position.z == pytest.approx(shaft.size.z / 2) and shaft.size.z > 10 * shaft.size.x
    tf = ft.FrameTransform.FromString([d for _, d in _messages(path, TF_TOPIC)][2])
    assert tf.child_frame_id == "tool_tip"
    x, y, z, w = tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w
    axis = np.array([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])  # the tool's +z
    np.testing.assert_allclose(axis, [np.sin(np.pi / 6), 0, np.cos(np.pi / 6)], atol=1e-9)


def test_view_shaft_follows_the_tool_axis(phantom):
    pytest.importorskip("viser")
    from view_helpers import free_port

    from forcectl.view.app import SessionView

    class Tilted:
        def tool_pose(self, q):
            a = float(q[0])
            return np.zeros(3), np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    view = SessionView(None, {"burr_radius_m": 1e-3}, port=free_port(), robot=Tilted())
    try:
        rec = {"t": 0.0, "tip_patient_0": 0.0, "tip_patient_1": 0.0, "tip_patient_2": 0.0, "q_0": np.pi / 6}
        view.feed(rec)
        view.render()
        w, x, y, z = view._shaft.wxyz  # noqa: SLF001 - the scene handle the view drew
        axis = np.array([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)])
        np.testing.assert_allclose(axis, [np.sin(np.pi / 6), 0, np.cos(np.pi / 6)], atol=1e-9)
        centre = np.asarray(view._shaft.position)  # noqa: SLF001
        np.testing.assert_allclose(centre / np.linalg.norm(centre), axis, atol=1e-9)  # above the burr, on the axis
    finally:
        view.close()


def test_view_redraws_the_drilled_bone_from_its_tiles(tmp_path, phantom):
    pytest.importorskip("viser")
    from view_helpers import free_port

    from forcectl.io import read_recording
    from forcectl.view.app import SessionView
    from forcectl.view.records import Timeline

    tl = Timeline(read_recording(write_session(tmp_path / "s.mcap", phantom, n=600)).ticks)
    view = SessionView(phantom, {"burr_radius_m": 1e-3}, port=free_port(), mesh_period_s=1e9)
    try:
        for i in range(len(tl)):
            view.feed(tl.record(i))
        view.settle()
        removed = view.carver.removed
        assert removed.any()
        drilled = {m.name: m for m in structure_meshes(phantom, removed=removed, names=view.carver.names, step=1)}
        shown = {m.name: m for m in view.carver.merged()}
        for name, m in drilled.items():
            assert _area(shown[name].vertices, shown[name].faces) == pytest.approx(_area(m.vertices, m.faces), rel=1e-9)
        assert len(view._meshes["cortical_bone"].vertices) == len(shown["cortical_bone"].vertices)  # noqa: SLF001
    finally:
        view.close()
