"""Tests for the body model (`apsojax.body`): DOF order (paper Table 1 / eq. 3), forward kinematics under jit and
vmap, bone-length invariants, axis conventions, limits, named poses and `BodyDims` files."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apsojax import body as B
from apsojax.body import Body, BodyDims, BodyError, joint_positions, pose_from_dict, pose_to_dict
from apsojax.sequence import load_sequence

TRACES: collections.Counter[str] = collections.Counter()
SEED = 20100  # fixed and visible

# Written out from the paper (Table 1 and eq. 3): r_x r_y r_z, then each node's DOFs in node order 1..13.
PAPER_DOFS = (
    "rx ry rz alpha1 beta1 gamma1 beta2 gamma2 alpha3 beta3 alpha4 beta4 gamma4 beta5 alpha6 beta6 "
    "alpha7 beta7 gamma7 beta8 alpha9 beta9 gamma9 alpha10 beta10 gamma10 beta11 alpha12 beta12 gamma12 beta13"
).split()

# DATASET.md joint order (the HumanEva 15).
DATASET_JOINTS = (
    "pelvis thorax head lshoulder lelbow lwrist rshoulder relbow rwrist lhip lknee lankle rhip rknee rankle"
).split()

J = {n: i for i, n in enumerate(DATASET_JOINTS)}

# (joint a, joint b, BodyDims length): joints a fixed distance apart whatever the pose.
BONES = (
    ("pelvis", "thorax", "torso"),
    ("thorax", "head", "neck_head"),
    ("thorax", "lshoulder", "clavicle"),
    ("thorax", "rshoulder", "clavicle"),
    ("lshoulder", "lelbow", "upper_arm"),
    ("rshoulder", "relbow", "upper_arm"),
    ("lelbow", "lwrist", "forearm"),
    ("relbow", "rwrist", "forearm"),
    ("pelvis", "lhip", "hip_half_width"),
    ("pelvis", "rhip", "hip_half_width"),
    ("lhip", "lknee", "thigh"),
    ("rhip", "rknee", "thigh"),
    ("lknee", "lankle", "shin"),
    ("rknee", "rankle", "shin"),
)


def random_poses(n: int, seed: int = SEED, body: Body | None = None) -> np.ndarray:
    """``n`` poses uniform within the joint limits (root position within ±2 m, so float32 stays sub-0.01 mm)."""
    body = Body.create() if body is None else body
    lim = np.asarray(body.limits, np.float64)
    rng = np.random.default_rng(seed)
    poses = rng.uniform(lim[:, 0], lim[:, 1], size=(n, B.N_DOF))
    poses[:, :3] = rng.uniform(-2000.0, 2000.0, size=(n, 3))
    return poses.astype(np.float32)


@pytest.fixture(scope="module")
def body() -> Body:
    return Body.create()


def joints_of(body, **dofs) -> np.ndarray:
    return np.asarray(joint_positions(body, pose_from_dict(dofs)), np.float64)


# --- DOF and joint layout ----------------------------------------------------------------------


def test_dof_names_are_the_papers_order():
    assert len(PAPER_DOFS) == 31
    assert tuple(B.DOF_NAMES) == tuple(PAPER_DOFS)
    assert B.N_DOF == 31
    assert all(B.DOF_INDEX[n] == i for i, n in enumerate(PAPER_DOFS))


def test_thirteen_nodes_carry_every_rotational_dof_once():
    assert len(B.NODES) == 13
    rot = [d for node in B.NODES for d in node.dofs if d is not None]
    assert sorted(rot) == sorted(PAPER_DOFS[3:])
    assert len(rot) == len(set(rot)) == 28
    # only the root has no parent, and parents come before children
    assert [k for k, n in enumerate(B.NODES) if n.parent < 0] == [0]
    assert all(n.parent < k for k, n in enumerate(B.NODES))


def test_joint_names_are_dataset_order(example_path):
    assert tuple(B.JOINT_NAMES) == tuple(DATASET_JOINTS)
    assert tuple(load_sequence(example_path).joint_names) == tuple(DATASET_JOINTS)


# --- forward kinematics under jit / vmap --------------------------------------------------------


def test_fk_jit_and_vmap_equal_the_per_pose_loop(body):
    poses = random_poses(8)
    loop = np.stack([np.asarray(joint_positions(body, p)) for p in poses])
    jitted = np.stack([np.asarray(jax.jit(joint_positions)(body, p)) for p in poses])
    vmapped = np.asarray(jax.jit(jax.vmap(joint_positions, in_axes=(None, 0)))(body, jnp.asarray(poses)))
    batched = np.asarray(B.batch_joint_positions(body, jnp.asarray(poses)))
    assert loop.shape == (8, 15, 3)
    np.testing.assert_allclose(jitted, loop, atol=1e-2)
    np.testing.assert_allclose(vmapped, loop, atol=1e-2)
    np.testing.assert_allclose(batched, loop, atol=1e-2)
    # fk itself: rotations stay orthonormal
    R, t = jax.vmap(B.fk, in_axes=(None, 0))(body, jnp.asarray(poses))
    assert R.shape == (8, 13, 3, 3) and t.shape == (8, 13, 3)
    eye = np.broadcast_to(np.eye(3), R.shape)
    np.testing.assert_allclose(np.asarray(jnp.einsum("...ji,...jk->...ik", R, R)), eye, atol=1e-5)


def test_bone_lengths_are_invariant_under_random_poses(body):
    dims = BodyDims()
    joints = np.asarray(B.batch_joint_positions(body, jnp.asarray(random_poses(16, seed=SEED + 1))), np.float64)
    for a, b, length in BONES:
        d = np.linalg.norm(joints[:, J[a]] - joints[:, J[b]], axis=-1)
        np.testing.assert_allclose(d, dims.lengths[length], atol=2e-2, err_msg=f"|{a} - {b}| != {length}")


def test_root_translation_moves_every_joint_rigidly(body):
    p = random_poses(1, seed=SEED + 2)[0]
    q = p.copy()
    q[:3] += np.array([100.0, -200.0, 50.0], np.float32)
    d = np.asarray(joint_positions(body, q), np.float64) - np.asarray(joint_positions(body, p), np.float64)
    np.testing.assert_allclose(d, np.broadcast_to([100.0, -200.0, 50.0], d.shape), atol=1e-2)


# --- axis conventions -------------------------------------------------------------------------


def test_zero_pose_stands_upright_facing_x_with_left_at_plus_y(body):
    j = joints_of(body)
    # head above thorax above pelvis, along +z
    assert j[J["head"], 2] > j[J["thorax"], 2] > j[J["pelvis"], 2]
    np.testing.assert_allclose(j[J["head"], :2], j[J["pelvis"], :2], atol=1e-3)
    # ankles below knees below hips
    for s in "lr":
        assert j[J[f"{s}ankle"], 2] < j[J[f"{s}knee"], 2] < j[J[f"{s}hip"], 2]
    # the subject's left is +y (facing +x, z up: left = z × x = +y)
    for name in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        assert j[J["l" + name], 1] > 0 > j[J["r" + name], 1], name
    np.testing.assert_allclose(j[:, 0], 0.0, atol=1e-3)  # a flat body in the y-z plane
    # facing +x: the feet point forwards (toe end of the foot cone at +x, heel end behind)
    start, end = (np.asarray(a) for a in B.segment_axes(body, jnp.asarray(B.zero_pose())))
    for s in "lr":
        k = B.SEGMENT_NAMES.index(f"{s}foot")
        assert end[k, 0] > 0 > start[k, 0] and end[k, 0] - start[k, 0] == pytest.approx(BodyDims().lengths["foot"])


def test_knee_flexion_moves_the_ankle_backwards(body):
    a0 = joints_of(body)[J["lankle"]]
    bent = joints_of(body, beta11=0.6)
    assert bent[J["lankle"], 0] < a0[0] - 100.0
    np.testing.assert_allclose(bent[J["lknee"]], joints_of(body)[J["lknee"]], atol=1e-3)  # the knee stays
    assert joints_of(body, beta13=0.6)[J["rankle"], 0] < a0[0] - 100.0
    lo, hi = np.asarray(body.limits)[B.DOF_INDEX["beta11"]]
    assert hi > np.deg2rad(90) and lo <= 0.0  # flexion is the positive direction of the range


def test_elbow_flexion_moves_the_wrist_forwards(body):
    w0 = joints_of(body)[J["lwrist"]]
    assert joints_of(body, beta5=-0.6)[J["lwrist"], 0] > w0[0] + 100.0
    assert joints_of(body, beta8=-0.6)[J["rwrist"], 0] > w0[0] + 100.0
    lo, hi = np.asarray(body.limits)[B.DOF_INDEX["beta5"]]
    assert lo < -np.deg2rad(90) and hi >= 0.0


def test_gamma1_quarter_turn_faces_plus_y(body):
    j = joints_of(body, gamma1=np.pi / 2)
    # facing +y, the subject's left is −x; a bent knee's ankle goes back, i.e. towards −y
    assert j[J["lhip"], 0] < 0 < j[J["rhip"], 0]
    np.testing.assert_allclose(j[J["lhip"], 1], 0.0, atol=1e-3)
    bent = joints_of(body, gamma1=np.pi / 2, beta11=0.6)
    assert bent[J["lankle"], 1] < -100.0
    assert joints_of(body, gamma1=np.pi / 2, beta5=-0.6)[J["lwrist"], 1] > 100.0


def test_up_y_puts_the_head_along_plus_y():
    body = Body.create(up=(0.0, 1.0, 0.0))
    j = joints_of(body)
    d = j[J["head"]] - j[J["pelvis"]]
    np.testing.assert_allclose(d / np.linalg.norm(d), [0.0, 1.0, 0.0], atol=1e-5)
    L = BodyDims().lengths
    np.testing.assert_allclose(np.linalg.norm(d), L["torso"] + L["neck_head"], atol=1e-2)
    with pytest.raises(BodyError, match="up"):
        Body.create(up=(0.0, 0.0, 0.0))


# --- named poses ------------------------------------------------------------------------------


def test_pose_dict_round_trip_and_unknown_name():
    p = random_poses(1, seed=SEED + 3)[0]
    d = pose_to_dict(p)
    assert list(d) == list(PAPER_DOFS)
    np.testing.assert_array_equal(pose_from_dict(d), p)
    q = pose_from_dict({"beta11": 0.5, "rz": 900.0})
    assert q.shape == (31,) and q[B.DOF_INDEX["beta11"]] == np.float32(0.5) and q[2] == 900.0
    assert np.count_nonzero(q) == 2
    based = pose_from_dict({"beta11": 0.25}, base=p)
    assert based[B.DOF_INDEX["beta11"]] == np.float32(0.25)
    np.testing.assert_array_equal(np.delete(based, B.DOF_INDEX["beta11"]), np.delete(p, B.DOF_INDEX["beta11"]))
    assert p[B.DOF_INDEX["beta11"]] != np.float32(0.25)  # base not modified in place
    with pytest.raises(KeyError, match="beta14"):
        pose_from_dict({"beta14": 0.1})
    with pytest.raises(ValueError, match="31"):
        pose_to_dict(np.zeros(30))


# --- limits -------------------------------------------------------------------------------------


def test_limits_shape_order_and_clip(body):
    lim = np.asarray(body.limits)
    assert lim.shape == (31, 2)
    assert np.all(lim[:, 0] < lim[:, 1])
    np.testing.assert_allclose(lim, B.default_limits(), rtol=1e-6)
    big = jnp.full((3, 31), 1e7, jnp.float32)
    np.testing.assert_array_equal(np.asarray(body.clip(big)), np.broadcast_to(lim[:, 1], (3, 31)))
    np.testing.assert_array_equal(np.asarray(body.clip(-big)), np.broadcast_to(lim[:, 0], (3, 31)))
    inside = random_poses(4, seed=SEED + 4)
    np.testing.assert_array_equal(np.asarray(body.clip(jnp.asarray(inside))), inside)
    # custom limits are what clip uses
    custom = B.default_limits()
    custom[B.DOF_INDEX["beta11"]] = (0.0, 0.1)
    p = np.asarray(Body.create(limits=custom).clip(jnp.asarray(pose_from_dict({"beta11": 1.0}))))
    assert p[B.DOF_INDEX["beta11"]] == pytest.approx(0.1)
    with pytest.raises(BodyError, match="limits"):
        Body.create(limits=np.zeros((30, 2)))
    with pytest.raises(BodyError, match="limits"):
        Body.create(limits=custom[:, ::-1])


# --- BodyDims -----------------------------------------------------------------------------------


def test_body_dims_yaml_round_trip(tmp_path):
    dims = BodyDims({"thigh": 433.5, "shoulder_drop": -3.0}, {"head": (80.0, 90.0)})
    path = tmp_path / "subject.yaml"
    dims.to_yaml(path)
    back = BodyDims.from_yaml(path)
    assert back == dims
    assert back.lengths["thigh"] == 433.5 and back.radii["head"] == (80.0, 90.0)
    # missing entries take the defaults
    (tmp_path / "partial.yaml").write_text("lengths:\n  shin: 400\n")
    part = BodyDims.from_yaml(tmp_path / "partial.yaml")
    assert part.lengths["shin"] == 400.0 and part.lengths["thigh"] == BodyDims().lengths["thigh"]


def test_body_dims_from_joints_matches_ground_truth_distances(example_path):
    gt = np.asarray(load_sequence(example_path).ground_truth[0], np.float64)
    dims = BodyDims.from_joints(gt)
    dist = lambda a, b: np.linalg.norm(gt[J[a]] - gt[J[b]])  # noqa: E731
    expected = {
        "torso": dist("pelvis", "thorax"),
        "neck_head": dist("thorax", "head"),
        "clavicle": 0.5 * (dist("thorax", "lshoulder") + dist("thorax", "rshoulder")),
        "upper_arm": 0.5 * (dist("lshoulder", "lelbow") + dist("rshoulder", "relbow")),
        "forearm": 0.5 * (dist("lelbow", "lwrist") + dist("relbow", "rwrist")),
        "hip_half_width": 0.5 * dist("lhip", "rhip"),
        "thigh": 0.5 * (dist("lhip", "lknee") + dist("rhip", "rknee")),
        "shin": 0.5 * (dist("lknee", "lankle") + dist("rknee", "rankle")),
    }
    for k, v in expected.items():
        assert dims.lengths[k] == pytest.approx(v, abs=1e-3), k
    # and a body built from them reproduces those distances in any pose
    body = Body.create(dims)
    j = np.asarray(B.batch_joint_positions(body, jnp.asarray(random_poses(4, seed=SEED + 5, body=body))), np.float64)
    for a, b, length in BONES:
        np.testing.assert_allclose(np.linalg.norm(j[:, J[a]] - j[:, J[b]], axis=-1), dims.lengths[length], atol=2e-2)
    with pytest.raises(BodyError, match="15, 3"):
        BodyDims.from_joints(gt[:14])


@pytest.mark.parametrize(
    "text, match",
    [
        ("lengths: [unclosed\n", "not valid YAML"),
        ("- just\n- a list\n", "mapping"),
        ("bogus: 1\n", "mapping"),
        ("lengths:\n  femur: 400\n", "femur"),
        ("lengths:\n  thigh: -5\n", "thigh"),
        ("radii:\n  head: [80, -1]\n", "head"),
        ("radii:\n  tail: [1, 1]\n", "tail"),
    ],
)
def test_bad_body_files_raise_body_error_naming_the_file(tmp_path, text, match):
    path = tmp_path / "bad_body.yaml"
    path.write_text(text)
    with pytest.raises(BodyError, match=match) as e:
        BodyDims.from_yaml(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("text", ["lengths: [400, 410]\n", "radii: [1, 2]\n", "lengths: 5\n"])
def test_body_file_sections_that_are_not_mappings_raise_body_error(tmp_path, text):
    path = tmp_path / "bad_section.yaml"
    path.write_text(text)
    with pytest.raises(BodyError) as e:
        BodyDims.from_yaml(path)
    assert str(path) in str(e.value)


def test_missing_body_file_names_the_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(BodyError, match="not found") as e:
        BodyDims.from_yaml(path)
    assert str(path) in str(e.value)


def test_body_dims_validation():
    with pytest.raises(BodyError, match="thigh"):
        BodyDims({"thigh": 0.0})
    with pytest.raises(BodyError, match="thigh"):
        BodyDims({"thigh": float("nan")})
    BodyDims({"shoulder_drop": -5.0})  # an angle: may be negative


# --- compiled programs are reused across subjects -------------------------------------------------


def test_bodies_of_different_dims_share_treedef_and_compiled_program():
    a = Body.create(BodyDims())
    b = Body.create(BodyDims({"thigh": 380.0, "torso": 520.0}, {"head": (70.0, 70.0)}))
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    assert ta == tb
    assert [(x.shape, x.dtype) for x in la] == [(x.shape, x.dtype) for x in lb]

    @jax.jit
    def counted(body, pose):
        TRACES["joint_positions"] += 1
        return joint_positions(body, pose)

    pose = jnp.asarray(random_poses(1, seed=SEED + 6)[0])
    ja, jb = counted(a, pose), counted(b, pose)
    assert TRACES["joint_positions"] == 1
    # the second body really was used
    lk = J["lknee"]
    assert float(jnp.linalg.norm(jb[lk] - jb[J["lhip"]])) == pytest.approx(380.0, abs=1e-2)
    assert float(jnp.linalg.norm(ja[lk] - ja[J["lhip"]])) == pytest.approx(BodyDims().lengths["thigh"], abs=1e-2)


def test_level_batched_fk_equals_the_node_by_node_chain():
    import jax
    import jax.numpy as jnp
    from helpers import fk_chained

    from apsojax.body import Body, fk

    body = Body.create()
    u = jax.random.uniform(jax.random.key(1), (64, 31))
    poses = body.lower + u * (jnp.clip(body.upper, -3000, 3000) - jnp.clip(body.lower, -3000, 3000))
    poses = jnp.where(jnp.arange(31) < 3, jnp.clip(poses, -3000, 3000), poses)
    R1, t1 = jax.vmap(fk, (None, 0))(body, poses)
    R2, t2 = jax.vmap(fk_chained, (None, 0))(body, poses)
    np.testing.assert_allclose(np.asarray(R1), np.asarray(R2), atol=1e-5)
    np.testing.assert_allclose(np.asarray(t1), np.asarray(t2), atol=2e-3)
