"""Cameras: projection against OpenCV, jit/vmap, invalid points, calibration files and their errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from apsojax.cameras import (
    INVALID_UV,
    CalibrationError,
    Cameras,
    distort,
    in_image,
    load_calibration,
    project,
    save_calibration,
    save_calibration_opencv,
    to_camera,
)

TOL_PX = 1e-3
# Compiled once and shared: eager dispatch of the many small ops would dominate the test time.
project_jit = jax.jit(project)
in_image_jit = jax.jit(in_image)
distort_jit = jax.jit(distort)
to_camera_jit = jax.jit(to_camera)


def random_cameras(rng: np.random.Generator, n: int, size: tuple[int, int], radius: float = 4000.0) -> Cameras:
    """n cameras `radius` mm from the origin, random orientation, focal length and realistic distortion."""
    w, h = size
    K, dist, rot, t = [], [], [], []
    for _ in range(n):
        f = rng.uniform(0.7, 1.9) * w
        cx, cy = np.array([w, h]) / 2 + rng.uniform(-20, 20, 2)
        K.append([[f * rng.uniform(0.98, 1.02), 0, cx], [0, f, cy], [0, 0, 1]])
        k1, k2, p1, p2, k3 = rng.uniform([-0.3, -0.05, -2e-3, -2e-3, -0.03], [0.1, 0.2, 2e-3, 2e-3, 0.03])
        dist.append([k1, k2, p1, p2, k3])
        rvec = rng.normal(size=3)
        R = cv2.Rodrigues(rvec)[0]
        centre = rng.normal(size=3)
        centre *= radius / np.linalg.norm(centre)
        rot.append(rvec)
        t.append(-R @ centre)
    return Cameras.from_opencv([f"c{i}" for i in range(n)], size, K, dist, rot, t)


def opencv_uv(cams: Cameras, X: np.ndarray) -> np.ndarray:
    """cv2.projectPoints in float64 with the cameras' own (float32) numbers: (C, P, 2)."""
    f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
    return np.stack(
        [
            cv2.projectPoints(f64(X), f64(cams.R[c]), f64(cams.t[c]), f64(cams.K[c]), f64(cams.dist[c]))[0][:, 0]
            for c in range(cams.n)
        ]
    )


def points_in_view(rng: np.random.Generator, cams: Cameras, per_cam: int, depth: tuple[float, float]) -> np.ndarray:
    """float32 world points inside each camera's view cone at the given depths (mm): (C * per_cam, 3)."""
    out = []
    for c in range(cams.n):
        K, R, t = (np.asarray(a, dtype=np.float64) for a in (cams.K[c], cams.R[c], cams.t[c]))
        u, v = rng.uniform(0, cams.width, per_cam), rng.uniform(0, cams.height, per_cam)
        xn = 0.95 * np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=1)
        z = rng.uniform(*depth, per_cam)[:, None]
        out.append((np.concatenate([xn * z, z], axis=1) - t) @ R)
    return np.concatenate(out).astype(np.float32)


def seen_by_opencv(cams: Cameras, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cv2 pixels (C, P, 2), and which points a camera truly sees (C, P), all in float64.

    Seen: in front, in the image per cv2, and not folded in by the distortion polynomial (undistorted
    radius within 1.2x the image corners', where r (1 + k1 r^2 + k2 r^4 + k3 r^6) still grows).
    """
    ref = opencv_uv(cams, X)
    K, dist, R, t = (np.asarray(a, np.float64) for a in (cams.K, cams.dist, cams.R, cams.t))
    Xc = np.einsum("cij,pj->cpi", R, X.astype(np.float64)) + t[:, None]
    z = Xc[..., 2]
    r2 = np.sum((Xc[..., :2] / np.where(z > 1.0, z, 1.0)[..., None]) ** 2, axis=-1)
    corner2 = np.max(
        [
            ((u - K[:, 0, 2]) / K[:, 0, 0]) ** 2 + ((v - K[:, 1, 2]) / K[:, 1, 1]) ** 2
            for u in (0, cams.width)
            for v in (0, cams.height)
        ],
        axis=0,
    )
    s = np.linspace(0.0, 1.0, 65)[None, :, None] * r2[:, None, :]  # (C, 65, P) up to each point's radius
    k1, k2, k3 = (dist[:, i, None, None] for i in (0, 1, 4))
    monotone = np.all(1 + 3 * k1 * s + 5 * k2 * s**2 + 7 * k3 * s**3 > 0, axis=1)
    inside = (ref[..., 0] >= 0) & (ref[..., 0] < cams.width) & (ref[..., 1] >= 0) & (ref[..., 1] < cams.height)
    return ref, inside & (z > 1.0) & (r2 < 1.44 * corner2[:, None]) & monotone


def max_error_vs_opencv(cams: Cameras, X: np.ndarray) -> tuple[float, int]:
    """Largest |uv - cv2 uv| over the points the cameras see, and how many there were."""
    uv, valid = (np.asarray(a) for a in project_jit(cams, X))
    ref, seen = seen_by_opencv(cams, X)
    assert valid[seen].all()
    return float(np.abs(uv - ref)[seen].max()), int(seen.sum())


@pytest.fixture(scope="module")
def example_cams(example_path: Path) -> Cameras:
    order = yaml.safe_load((example_path / "sequence.yaml").read_text())["cameras"]
    return load_calibration(example_path / "calibration.yaml", names=order)


# ----------------------------------------------------------------------------------------------- projection


def test_example_matches_opencv(example_cams: Cameras, example_path: Path) -> None:
    joints = np.load(example_path / "ground_truth" / "joints.npy").reshape(-1, 3).astype(np.float32)
    rng = np.random.default_rng(0)
    X = np.concatenate([joints, points_in_view(rng, example_cams, 300, (500.0, 8000.0))])
    err, count = max_error_vs_opencv(example_cams, X)
    assert count > 1000
    assert err < TOL_PX


@pytest.mark.parametrize("size", [(640, 480), (1920, 1080)])
def test_random_cameras_match_opencv(size: tuple[int, int]) -> None:
    rng = np.random.default_rng(1)
    cams = random_cameras(rng, 6, size)
    X = points_in_view(rng, cams, 400, (300.0, 10000.0))
    err, count = max_error_vs_opencv(cams, X)
    assert count > 6 * 300
    assert err < TOL_PX


def test_skew_applied() -> None:
    rng = np.random.default_rng(2)
    cams = random_cameras(rng, 2, (640, 480))
    K = np.asarray(cams.K).copy()
    K[:, 0, 1] = [3.0, -2.0]
    skewed = Cameras(cams.names, cams.image_size, K, cams.dist, cams.R, cams.t)
    xn = jnp.asarray(rng.uniform(-0.3, 0.3, (2, 50, 2)), jnp.float32)
    plain, with_skew = np.asarray(distort_jit(cams, xn)), np.asarray(distort_jit(skewed, xn))
    # u gains s * yd, where yd = (v - cy) / fy is the distorted y the unskewed model already produced.
    yd = (plain[..., 1] - K[:, None, 1, 2]) / K[:, None, 1, 1]
    np.testing.assert_allclose(with_skew[..., 0], plain[..., 0] + K[:, None, 0, 1] * yd, atol=1e-3)
    np.testing.assert_array_equal(with_skew[..., 1], plain[..., 1])


def test_shapes_vmap_and_no_retrace(example_cams: Cameras) -> None:
    rng = np.random.default_rng(3)
    swarm = jnp.asarray(rng.normal(0.0, 400.0, (5, 7, 3)) + [0.0, 0.0, 900.0], jnp.float32)
    traces = []

    @jax.jit
    def batched(cams: Cameras, X: jax.Array) -> tuple[jax.Array, jax.Array]:
        traces.append(None)
        return jax.vmap(project, in_axes=(None, 0))(cams, X)

    uv, valid = batched(example_cams, swarm)
    batched(example_cams, swarm + 1.0)
    assert len(traces) == 1
    assert uv.shape == (5, 4, 7, 2) and valid.shape == (5, 4, 7) and valid.dtype == jnp.bool_
    assert uv.dtype == jnp.float32
    for i in range(swarm.shape[0]):
        uv_i, valid_i = project_jit(example_cams, swarm[i])
        np.testing.assert_array_equal(uv[i], uv_i)
        np.testing.assert_array_equal(valid[i], valid_i)
    # Leading batch axes broadcast directly as well, with the camera axis before the points.
    uv_b, valid_b = project_jit(example_cams, swarm)
    np.testing.assert_allclose(uv_b, uv, atol=1e-4)
    np.testing.assert_array_equal(valid_b, valid)
    assert to_camera_jit(example_cams, swarm[0]).shape == (4, 7, 3)


def test_centers_are_camera_origins(example_cams: Cameras) -> None:
    own = to_camera_jit(example_cams, example_cams.centers)[np.arange(4), np.arange(4)]
    np.testing.assert_allclose(own, 0.0, atol=1e-3)


def test_invalid_points_are_finite_and_flagged(example_cams: Cameras) -> None:
    cams = example_cams
    R, t = np.asarray(cams.R[0], np.float64), np.asarray(cams.t[0], np.float64)
    in_cam0 = lambda Xc: ((np.asarray(Xc, np.float64) - t) @ R).astype(np.float32)  # noqa: E731
    X = np.concatenate(
        [
            np.asarray(cams.centers),  # exactly at each camera centre
            in_cam0([[0.0, 0.0, -1000.0], [10.0, 5.0, 0.0], [1.0, 1.0, 0.5]]),  # behind, in the lens plane, too close
            in_cam0([[5000.0, 0.0, 100.0], [-3e5, 2e5, 1000.0]]),  # far outside the field of view
            np.float32([[3e38, -3e38, 3e38], [1e30, 1e30, -1e30]]),  # huge but finite; the second is in cam2's view
        ]
    )
    uv, valid = project_jit(cams, X)
    assert np.isfinite(np.asarray(uv)).all()
    assert not np.asarray(valid[0, 4:9]).any()
    assert not np.asarray(valid[np.arange(4), np.arange(4)]).any()
    assert not np.asarray(valid[:, -2]).any()  # overflows to inf in the camera frame
    np.testing.assert_array_equal(np.asarray(uv)[~np.asarray(valid)], INVALID_UV)
    assert not np.asarray(in_image_jit(cams, uv))[~np.asarray(valid)].any()
    grad = jax.jit(jax.grad(lambda X: project(cams, X)[0].sum()))(jnp.asarray(X))
    assert np.isfinite(np.asarray(grad)).all()


def test_strong_barrel_fold_is_invalid() -> None:
    # k1 = -0.4: r (1 + k1 r^2) peaks at r = 0.91 and folds back; a point at r = 1.5 lands at r_d = 0.15,
    # inside a 640x480 image, but is outside the lens's view.
    K = [[500, 0, 320], [0, 500, 240], [0, 0, 1]]
    cams = Cameras.from_opencv(["c"], (640, 480), [K], [[-0.4, 0, 0, 0, 0]], [np.eye(3)], [[0, 0, 0]])
    X = jnp.float32([[1500.0, 0.0, 1000.0], [500.0, 0.0, 1000.0]])
    folded = distort_jit(cams, X[None, :, :2] / 1000.0)
    assert np.asarray(in_image_jit(cams, folded))[0, 0]
    _, valid = project_jit(cams, X)
    np.testing.assert_array_equal(valid, [[False, True]])


def test_in_image_bounds(example_cams: Cameras) -> None:
    uv = jnp.float32([[-0.5, 0.0], [-0.51, 0.0], [639.49, 479.49], [639.5, 0.0], [0.0, 479.5], [jnp.nan, 0.0]])
    inside = in_image_jit(example_cams, jnp.broadcast_to(uv, (4, 6, 2)))
    np.testing.assert_array_equal(inside[0], [True, False, True, False, False, False])


# ----------------------------------------------------------------------------------------------- the stack


def test_cameras_stack(example_cams: Cameras) -> None:
    cams = example_cams
    assert cams.n == 4 and (cams.width, cams.height) == (640, 480) and cams.names == ("cam0", "cam1", "cam2", "cam3")
    sub = cams.select(["cam2", 0])
    assert sub.names == ("cam2", "cam0")
    np.testing.assert_array_equal(sub.R, cams.R[np.array([2, 0])])
    with pytest.raises(ValueError, match="cam9"):
        cams.select(["cam9"])
    with pytest.raises(ValueError, match="unique"):
        cams.select(["cam1", 1])
    with pytest.raises(ValueError, match=r"cam0: 640x480, cam1: 800x600"):
        two = (a[:2] for a in (cams.K, cams.dist, cams.R, cams.t))
        Cameras.from_opencv(["cam0", "cam1"], [(640, 480), (800, 600)], *two)
    with pytest.raises(ValueError, match="shape"):
        Cameras(("a",), (640, 480), cams.K[:2], cams.dist[:1], cams.R[:1], cams.t[:1])


# ----------------------------------------------------------------------------------------------- files


def assert_same(a: Cameras, b: Cameras) -> None:
    assert a.names == b.names and a.image_size == b.image_size
    for field in ("K", "dist", "R", "t"):
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=1e-9, atol=0)


def test_example_loads_in_given_order(example_cams: Cameras, example_path: Path) -> None:
    assert example_cams.names == ("cam0", "cam1", "cam2", "cam3")
    raw = yaml.safe_load((example_path / "calibration.yaml").read_text())
    np.testing.assert_allclose(example_cams.K[1], raw["cam1"]["K"], rtol=1e-7)
    np.testing.assert_allclose(example_cams.t[3], raw["cam3"]["t"], rtol=1e-7)
    picked = load_calibration(example_path / "calibration.yaml", names=["cam3", "cam1"])
    assert picked.names == ("cam3", "cam1")
    np.testing.assert_array_equal(picked.R, example_cams.R[np.array([3, 1])])


def test_save_calibration_round_trip(tmp_path: Path) -> None:
    cams = random_cameras(np.random.default_rng(4), 3, (1280, 720))
    save_calibration(tmp_path / "calibration.yaml", cams)
    assert_same(load_calibration(tmp_path / "calibration.yaml"), cams)


@pytest.mark.parametrize("suffix", [".xml", ".yml", ".yaml"])
def test_save_opencv_round_trip(tmp_path: Path, example_cams: Cameras, suffix: str) -> None:
    path = tmp_path / f"rig{suffix}"
    save_calibration_opencv(path, example_cams)
    assert_same(load_calibration(path), example_cams)
    assert_same(load_calibration(path, names=["cam2"]), example_cams.select(["cam2"]))


@pytest.mark.parametrize("suffix", [".xml", ".yml"])
def test_handwritten_filestorage(tmp_path: Path, example_cams: Cameras, suffix: str) -> None:
    """A rig export written with cv2.FileStorage directly: metadata beside per-camera nodes, rvec / tvec."""
    path = tmp_path / f"export{suffix}"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("calibration_time", "2024-01-01")
    fs.write("nframes", 40)
    for c, name in enumerate(example_cams.names):
        fs.startWriteStruct(name, cv2.FILE_NODE_MAP)
        fs.write("camera_matrix", np.asarray(example_cams.K[c], np.float64))
        fs.write("distortion_coefficients", np.asarray(example_cams.dist[c, :4], np.float64).reshape(1, 4))
        fs.write("rvec", cv2.Rodrigues(np.asarray(example_cams.R[c], np.float64))[0])
        fs.write("tvec", np.asarray(example_cams.t[c], np.float64).reshape(3, 1))
        fs.startWriteStruct("image_size", cv2.FILE_NODE_SEQ)
        fs.write("", 640)
        fs.write("", 480)
        fs.endWriteStruct()
        fs.endWriteStruct()
    fs.release()
    cams = load_calibration(path)
    assert cams.names == example_cams.names and cams.image_size == (640, 480)
    np.testing.assert_allclose(cams.R, example_cams.R, atol=1e-6)
    np.testing.assert_allclose(cams.t, example_cams.t, rtol=1e-7)
    np.testing.assert_allclose(cams.dist, example_cams.dist, atol=0)


def test_single_camera_filestorage(tmp_path: Path, example_cams: Cameras) -> None:
    """OpenCV's calibration sample layout: one camera at top level, named by the file stem."""
    path = tmp_path / "left.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.asarray(example_cams.K[0], np.float64))
    fs.write("distortion_coefficients", np.r_[np.asarray(example_cams.dist[0], np.float64), 0, 0, 0].reshape(8, 1))
    fs.write("R", np.asarray(example_cams.R[0], np.float64))
    fs.write("t", np.asarray(example_cams.t[0], np.float64))
    fs.release()
    cam0 = example_cams.select(["cam0"])
    assert_same(load_calibration(path), Cameras(("left",), cam0.image_size, cam0.K, cam0.dist, cam0.R, cam0.t))
    assert load_calibration(path, names=["left"]).names == ("left",)


# ------------------------------------------------------------------------------------------ bad input

GOOD = {
    "image_size": [640, 480],
    "K": [[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]],
    "dist": [-0.05, 0.01, 0.0, 0.0, 0.0],
    "R": np.eye(3).tolist(),
    "t": [0.0, 0.0, 4000.0],
}


def with_entry(**changes: object) -> str:
    entry = {**GOOD, **changes}
    entry = {k: v for k, v in entry.items() if v is not None}
    return yaml.safe_dump({"cam0": GOOD, "cam1": entry}, default_flow_style=None)


BAD = {
    "unparseable": ("cam0: {K: [1, 2\n", "parse"),
    "not_a_mapping": ("- 1\n- 2\n", "mapping"),
    "empty": ("", "mapping"),
    "missing_key": (with_entry(dist=None), "missing key 'dist'"),
    "K_shape": (with_entry(K=[[600.0, 0.0, 319.5], [0.0, 600.0, 239.5]]), "3x3"),
    "K_text": (with_entry(K="identity"), "numbers"),
    "K_form": (with_entry(K=[[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.1, 1.0]]), "[0, 0, 1]"),
    "focal": (with_entry(K=[[-600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]]), "positive"),
    "dist_count": (with_entry(dist=[0.1, 0.2, 0.3]), "coefficients, got 3"),
    "dist_rational": (with_entry(dist=[0.1, 0.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0]), "unsupported"),
    "nan": (with_entry(t=[0.0, float("nan"), 4000.0]), "NaN"),
    "inf": (with_entry(dist=[float("inf"), 0.0, 0.0, 0.0, 0.0]), "inf"),
    "not_orthonormal": (with_entry(R=[[1.0, 0.01, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "orthonormal"),
    "reflection": (with_entry(R=[[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "determinant"),
    "t_count": (with_entry(t=[0.0, 4000.0]), "3 numbers"),
    "size_float": (with_entry(image_size=[640.5, 480]), "image size"),
    "size_negative": (with_entry(image_size=[640, -480]), "image size"),
    "size_count": (with_entry(image_size=[640]), "image size"),
    "size_mismatch": (with_entry(image_size=[800, 600]), "share one image size"),
    # a block copied and renamed (another lens, the same place and direction): its view would count twice
    "same_camera": (with_entry(K=[[700.0, 0.0, 319.5], [0.0, 700.0, 239.5], [0.0, 0.0, 1.0]]), "are one camera"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_calibration(tmp_path: Path, case: str) -> None:
    text, problem = BAD[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(text)
    with pytest.raises(CalibrationError) as info:
        load_calibration(path)
    assert path.name in str(info.value) and problem in str(info.value)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(CalibrationError, match=r"nowhere\.yaml.*not found"):
        load_calibration(tmp_path / "nowhere.yaml")
    path = tmp_path / "calibration.yaml"
    path.write_text(yaml.safe_dump({"cam0": GOOD}))
    with pytest.raises(CalibrationError, match=r"calibration\.yaml.*'cam7'.*not found"):
        load_calibration(path, names=["cam0", "cam7"])
    broken = {
        "broken.xml": '<?xml version="1.0"?>\n<opencv_storage>\n<cam0><K>1 2',
        "broken.yml": "%YAML:1.0\nc: [1, 2\n",
    }
    for name, text in broken.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(CalibrationError, match=rf"{name}.*parse"):
            load_calibration(tmp_path / name)
    wrong = tmp_path / "wrong.xml"
    fs = cv2.FileStorage(str(wrong), cv2.FILE_STORAGE_WRITE)
    fs.startWriteStruct("cam0", cv2.FILE_NODE_MAP)
    for key, value in {"K": np.eye(3)[:2], "D": np.zeros(5), "R": np.eye(3), "T": np.zeros(3)}.items():
        fs.write(key, value)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.endWriteStruct()
    fs.release()
    with pytest.raises(CalibrationError, match=r"wrong\.xml.*'cam0'.*3x3"):
        load_calibration(wrong)
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(CalibrationError, match=r"binary\.yaml.*read"):
        load_calibration(binary)
