"""The sequence driver: a `Tracker` runs the compiled frame program (`apsojax.track`) over a sequence's frames,
with trials as a vmap axis, sharded over devices, and hands each frame's records to a callback.

One compiled program per (configuration, shapes): ``_frame_batched`` (trials vmapped), ``_frame_sharded``
(trials split over a device mesh with ``shard_map``) and ``_frame_chunked`` (chunks × trials, each chunk its own
frame).
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import adaptive
from .apf import apf_frame
from .body import Body, joint_positions
from .cameras import Cameras, check_in_view
from .fitness import Observations, make_model
from .hierarchy import Hierarchy
from .results import TrackResult
from .track import FrameRecord, Memory, Problem, TrackerConfig, TrackerParams, TrackState, init_state, track_frame

__all__ = ["Tracker", "trial_mesh", "frame_program", "TRIAL_AXIS"]

TRIAL_AXIS = "trials"


def _trials(config: TrackerConfig, obs_axis):
    """``track_frame`` vmapped over trials (``obs_axis=None``: one frame's observations for all), or over
    chunks × trials (``obs_axis=0``: each chunk its own frame)."""
    frame = apf_frame if config.method == "apf" else track_frame
    trials = jax.vmap(lambda pr, p, s: frame(pr, p, s, config), in_axes=(None, None, 0))
    if obs_axis is None:
        return trials
    problem_axes = Problem(None, None, 0, None)
    return jax.vmap(trials, in_axes=(problem_axes, None, 0))


@eqx.filter_jit
def _frame_batched(problem: Problem, params: TrackerParams, states: TrackState, config: TrackerConfig):
    return _trials(config, None)(problem, params, states)


@eqx.filter_jit
def _frame_chunked(problem: Problem, params: TrackerParams, states: TrackState, config: TrackerConfig):
    return _trials(config, 0)(problem, params, states)


@eqx.filter_jit
def _frame_sharded(problem, params, states, config: TrackerConfig, mesh, obs_axis=None):
    P = jax.sharding.PartitionSpec
    problem_spec = Problem(P(), P(), P() if obs_axis is None else P(TRIAL_AXIS), P())
    # NOTE: shard_map rather than a sharded vmap: each device runs its own trials' while-loops (APSO repeats,
    # PSO iterations) to their own end, with no cross-device agreement on loop conditions per iteration.
    return jax.shard_map(
        _trials(config, obs_axis),
        mesh=mesh,
        in_specs=(problem_spec, P(), P(TRIAL_AXIS)),
        out_specs=P(TRIAL_AXIS),
        check_vma=False,
    )(problem, params, states)


def trial_mesh(n_trials: int, devices=None) -> jax.sharding.Mesh | None:
    """A 1-D mesh over ``devices`` (default: every visible device) for sharding ``n_trials`` batched trials.

    Uses the largest number of devices that divides ``n_trials`` evenly; ``None`` when that is one device
    (nothing to shard). Under ``jax.distributed`` (multi-host), ``jax.devices()`` lists every host's devices
    and the mesh spans hosts; :meth:`Tracker.run` then needs ``devices=jax.local_devices()`` per process (it
    reads records back with ``np.asarray``), see the README.
    """
    devices = list(jax.devices() if devices is None else devices)
    d = max(k for k in range(1, len(devices) + 1) if n_trials % k == 0)
    return None if d == 1 else jax.sharding.Mesh(np.asarray(devices[:d]), (TRIAL_AXIS,))


def frame_program(problem: Problem, params, states, config, mesh=None, chunked: bool = False):
    """Run one frame for a batch of trials (``states`` with a leading trial axis) in one compiled call; with a
    ``mesh`` (see :func:`trial_mesh`) the trials are split across its devices. With ``chunked``, ``states`` is
    (chunks, trials) and ``problem.observations`` has a leading chunk axis (each chunk tracks its own frame)."""
    if mesh is not None:
        return _frame_sharded(problem, params, states, config, mesh, 0 if chunked else None)
    if chunked:
        return _frame_chunked(problem, params, states, config)
    return _frame_batched(problem, params, states, config)


class _Prefetch:
    """``(frame, make(frame))`` for each frame in order, made up to ``depth`` frames ahead in a worker thread
    (a bounded queue: memory stays bounded on long sequences); an exception in the worker is raised by the
    consumer at the frame it happened, and leaving the ``with`` block early stops the worker."""

    def __init__(self, make, frames, depth: int):
        self.make, self.frames, self.depth = make, list(frames), int(depth)

    def __enter__(self):
        if self.depth <= 0:
            return ((f, self.make(f)) for f in self.frames)
        self.queue: queue.Queue = queue.Queue(maxsize=self.depth)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._work, name="apsojax-prefetch", daemon=True)
        self.thread.start()
        return self._items()

    def _work(self):
        for f in self.frames:
            try:
                item = (f, self.make(f), None)
            except BaseException as e:  # handed to the consumer, which raises it
                item = (f, None, e)
            while not self.stop.is_set():
                try:
                    self.queue.put(item, timeout=0.1)
                    break
                except queue.Full:
                    continue
            if self.stop.is_set() or item[2] is not None:
                return

    def _items(self):
        for _ in self.frames:
            f, value, error = self.queue.get()
            if error is not None:
                raise error
            yield f, value

    def __exit__(self, *exc):
        if self.depth > 0:
            self.stop.set()
            self.thread.join(timeout=60)


def _host(rec: FrameRecord) -> FrameRecord:
    return FrameRecord(*(np.asarray(a) for a in rec))


class Tracker:
    """Tracks sequences: owns the model, cameras, hierarchy, parameters and the compiled frame program.

    **Arguments:**
    - `cameras`: the rig (`Cameras`).
    - `dims`: the subject's `BodyDims` (see :meth:`for_sequence` to estimate them from a sequence).
    - `config`: `TrackerConfig` (static choices).
    - `hierarchy`: the steps (`Hierarchy`); default: the method's (Table 2 with the config's scoring, or the
      flat 31-D step for ``"pso"``). A user-defined hierarchy needs its own thresholds for APSO's fixed (§6.2) rule,
      not for the online rule (the default).
    - `thresholds`: APSO's τ0/τ1 (`adaptive.Thresholds`); default: the bundled ones for this configuration.
    - `observe_config`: image-cue settings (`observe.ObserveConfig`).
    - `params`: `TrackerParams`, overriding `thresholds`; default: the configuration file's defaults
      (:meth:`apsojax.config.RunConfig.params`).
    - `up`: the world's up direction.
    """

    def __init__(
        self,
        cameras: Cameras,
        dims,
        config: TrackerConfig = TrackerConfig(),
        *,
        hierarchy: Hierarchy | None = None,
        thresholds=None,
        observe_config=None,
        params: TrackerParams | None = None,
        up=(0.0, 0.0, 1.0),
    ):
        from .config import RunConfig
        from .observe import ObserveConfig

        self.cameras = cameras
        self.dims = dims
        self.body = Body.create(dims, up=up)
        self.config = config
        self.model = make_model(self.body, config.fitness)
        self.hierarchy = config.hierarchy() if hierarchy is None else hierarchy
        self.observe_config = ObserveConfig() if observe_config is None else observe_config
        if params is None:
            params = RunConfig(tracking=config).params(self.hierarchy.n_steps, thresholds=thresholds)
        if params.tau0.shape != (self.hierarchy.n_steps,):
            raise ValueError(
                f"params have thresholds for {params.tau0.shape[0]} steps, the hierarchy has {self.hierarchy.n_steps}"
            )
        self.params = params
        self.calibration = None
        self.keypoints = None
        """(frames, C, 15, 3) 2D keypoints of the model's joints in the sequence's pixels (x, y, confidence),
        e.g. `apsojax.initialise.sequence_keypoints`, or None: each frame's observations carry its row, and the
        fitness its keypoint term (`apsojax.fitness`); a frame past the end has none."""
        self.keypoint_source = None
        """The folder `keypoints` was read from, or None: a run folder records it (summary.json ``keypoints``)
        so that ``apsojax track --resume`` reads the same keypoints again."""

    @classmethod
    def for_sequence(
        cls,
        seq,
        config: TrackerConfig = TrackerConfig(),
        *,
        dims=None,
        frame: int = 0,
        pose=None,
        calibrate: bool | None = None,
        **kw,
    ) -> "Tracker":
        """A tracker for ``seq`` with the body of :func:`apsojax.calibrate.resolve_body`: lengths from ``dims``
        or from ``frame``'s ground truth; radii calibrated (default: when the lengths were estimated) to
        ``frame``'s images at ``pose`` (the initial pose, default: IK of that frame's ground truth)."""
        from .calibrate import resolve_body

        dims, cal = resolve_body(
            seq,
            dims=dims,
            frame=frame,
            pose=pose,
            calibrate=calibrate,
            fitness=config.fitness,
            observe_config=kw.get("observe_config"),
        )
        tracker = cls(seq.cameras, dims, config, up=seq.up, **kw)
        tracker.calibration = cal
        return tracker

    def pose_from_ground_truth(self, seq, frame: int = 0):
        """IK of one frame's ground-truth joints: the usual initial pose."""
        from .ik import fit_pose

        if seq.ground_truth is None:
            raise ValueError(f"{seq.path}: the sequence has no ground truth; give an initial pose")
        return fit_pose(self.body, np.asarray(seq.ground_truth[frame])).pose

    def observations(
        self, seq, frame: int, *, missing_views: str | None = None, lost: list | None = None
    ) -> Observations:
        """One frame's device observations (`apsojax.observe.frame_observations`) with this tracker's settings,
        ``missing_views`` overriding its ``observe_config.missing_views``. A lost view's line
        (`apsojax.observe.Observation.lost`) is appended to ``lost`` when given (:meth:`run`'s worker thread:
        the tracking loop warns when it reaches the frame), else warned here (`LostViewWarning`)."""
        from .observe import frame_observations

        oc = self.observe_config
        if missing_views is not None:
            oc = dataclasses.replace(oc, missing_views=missing_views)
        kp = self.keypoints
        kp = None if kp is None or not 0 <= frame < len(kp) else kp[frame]
        return frame_observations(seq, frame, oc, self.config.fitness.coverage_points, self.cameras, lost, kp)

    def problem(self, obs: Observations) -> Problem:
        """This tracker's problem for one frame's (or a stack of frames') observations."""
        return Problem(self.model, self.cameras, obs, self.hierarchy)

    def init(self, pose0, n_trials: int = 1, seed: int = 0, *, key=None) -> TrackState:
        """Batched initial state: ``n_trials`` trials from the same pose; trial i's key is
        ``fold_in(key, i)`` with ``key = jax.random.key(seed)`` unless given."""
        from .track import check_pose

        check_pose(pose0)  # here, on the host, so the error is not wrapped in a vmap traceback
        # NOTE (issue 9): under the online rule the first frame has no statistics, so no repeat can fire in it;
        # it is searched at w2 (as HPSO) rather than w0: the motion into frame 1 is unknown, and its qualities
        # seed the running statistics every later threshold is set from. Measured on the run (7 m/s, 2 trials):
        # starting at w0 left frame 1 62 mm off (HPSO 8 mm) and the run at 33 mm (HPSO 23). The fixed §6.2
        # rule has its thresholds from the start and keeps the paper's w0.
        fixed_rule = self.config.method == "apso" and not bool(self.params.online)
        level = 0 if fixed_rule else adaptive.TOP_LEVEL
        key = jax.random.key(seed) if key is None else key
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n_trials))
        return jax.vmap(lambda k: init_state(pose0, k, self.hierarchy.n_steps, level))(keys)

    def resume_state(self, result: TrackResult, pose0, n_trials: int, seed: int = 0, *, key=None) -> TrackState:
        """The batched state after the last frame of ``result`` (e.g. a run folder's records,
        :func:`apsojax.results.read_run`) of a run started from ``pose0`` with ``n_trials`` and ``seed``/``key``:
        with it, :meth:`run` continues that run bitwise as if it had never stopped."""
        state = self.init(pose0, n_trials, seed, key=key)
        k = len(result.frames)
        if k == 0:
            return state
        if result.poses.shape[0] != n_trials or result.next_level.shape[-1] != self.hierarchy.n_steps:
            raise ValueError(
                f"the records hold {result.poses.shape[0]} trials of {result.next_level.shape[-1]} "
                f"steps; this run has {n_trials} trials of {self.hierarchy.n_steps} steps"
            )
        previous = result.poses[:, -2] if k > 1 else state.pose
        return TrackState(
            jnp.asarray(result.poses[:, -1], jnp.float32),
            jnp.asarray(previous, jnp.float32),
            jnp.asarray(result.next_level[:, -1], jnp.int32),
            state.key,
            jnp.full((n_trials,), k, jnp.int32),
            Memory.from_flat(result.memory[:, -1], self.hierarchy.n_steps),
        )

    def step(self, states: TrackState, obs: Observations, mesh=None) -> tuple[TrackState, FrameRecord]:
        """One frame for every trial in ``states`` (one compiled call; sharded over ``mesh`` if given)."""
        return frame_program(self.problem(obs), self.params, states, self.config, mesh)

    def run(
        self,
        seq,
        pose0=None,
        *,
        trials: int = 1,
        seed: int = 0,
        start: int = 0,
        stop: int | None = None,
        progress: bool = True,
        batch: bool = True,
        devices=None,
        on_frame=None,
        key=None,
        state: TrackState | None = None,
        first: int | None = None,
        prefetch: int = 2,
        missing_views: str | None = None,
    ) -> TrackResult:
        """Track frames ``start+1 .. stop-1`` of ``seq`` from ``pose0`` at frame ``start`` (default: IK of the
        ground truth there).

        With ``batch`` (default) the ``trials`` run as one vmapped program per frame, sharded over
        ``devices`` (default: every visible device; see :func:`trial_mesh`). Without it they run one after
        another through the same compiled single-trial program: under vmap, APSO's while-loops run in
        lockstep until the slowest trial is done, so a batch costs what its worst trial costs, while alone
        each trial really skips the iterations it saves. ``on_frame(frame, record, seconds)``, if given, is
        called after every frame with that frame's `FrameRecord` (NumPy, leading trial axis) and the seconds
        its call took, e.g. to append it to a run folder, so that an interruption loses nothing. ``key``
        (default ``jax.random.key(seed)``) is the run's key: trial i draws from ``fold_in(key, i)``.

        To continue a run (e.g. :func:`apsojax.results.resume_state` of a run folder), pass its batched
        ``state`` and the ``first`` frame still to track: the frames ``first .. stop-1`` are tracked from it,
        bitwise as the uninterrupted run tracks them.

        The observations of the next ``prefetch`` frames are read and prepared in a worker thread while the
        device searches the current one (0: in series); errors there surface here, naming the file.

        ``missing_views`` (default: the tracker's ``observe_config.missing_views``, ``"error"`` unless set):
        ``"skip"`` tracks a frame whose view is missing or unreadable on its other views (weight 0 in the
        fitness, the same compiled program), with a `apsojax.observe.LostViewWarning` naming the file when the
        frame is tracked; the record's ``views`` says which views each frame used. A frame left with fewer
        than `apsojax.observe.MIN_VIEWS` views stops the run with a `SequenceError` naming it.
        """
        from tqdm.auto import tqdm

        from .observe import warn_lost

        if missing_views not in (None, "error", "skip"):
            raise ValueError(f"missing_views must be 'error' or 'skip', got {missing_views!r}")

        def observed(f):  # in the worker thread: no warning there
            lost: list[str] = []
            return self.observations(seq, f, missing_views=missing_views, lost=lost), tuple(lost)

        stop = seq.n_frames if stop is None else stop
        if state is None:
            pose0 = self.pose_from_ground_truth(seq, start) if pose0 is None else pose0
            state = self.init(pose0, trials, seed, key=key)  # checks the pose
            # on the host, before any frame compiles: a rig that sees no body would "track" fitness 2 to the end
            joints0 = joint_positions(self.body, jnp.asarray(pose0, jnp.float32))
            where = f"{getattr(seq, 'path', 'the sequence')} (the tracker's cameras)"
            check_in_view(self.cameras, joints0, f"frame {start}", where)
        trials = int(state.pose.shape[0])
        first = start + 1 if first is None else first
        groups = [slice(0, trials)] if batch else [slice(i, i + 1) for i in range(trials)]
        mesh = trial_mesh(trials, devices) if batch else None
        if mesh is not None:  # placed as the program returns it, so the second frame does not compile again
            spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(TRIAL_AXIS))
            state = jax.device_put(state, spec)
        records, seconds = [], []
        frames = range(first, stop)
        with _Prefetch(observed, frames, prefetch) as prepared:
            bar = tqdm(
                prepared, total=len(frames), desc=f"{self.config.method} {seq.name}", disable=not progress, unit="frame"
            )
            for f, (obs, lost) in bar:
                warn_lost(lost)  # here, as the frame is tracked (the worker may be frames ahead)
                t0 = time.perf_counter()
                new, recs = [], []
                for g in groups:
                    s, rec = self.step(jax.tree.map(lambda a: a[g], state), obs, mesh)
                    new.append(s)
                    recs.append(rec)
                state = jax.tree.map(lambda *a: jnp.concatenate(a), *new) if len(new) > 1 else new[0]
                rec = _host(jax.tree.map(lambda *a: jnp.concatenate(a), *recs) if len(recs) > 1 else recs[0])
                seconds.append(time.perf_counter() - t0)
                records.append(rec)
                if on_frame is not None:
                    on_frame(f, rec, seconds[-1])
        return TrackResult.from_records(records, seconds, np.asarray(frames))

    def run_chunks(
        self,
        seq,
        chunks: int,
        *,
        trials: int = 1,
        seed: int = 0,
        start: int = 0,
        stop: int | None = None,
        progress: bool = True,
        devices=None,
    ) -> TrackResult:
        """Track ``start .. stop-1`` as ``chunks`` independent pieces run side by side (one program per step
        of all chunks, sharded over ``devices`` by chunk), for long sequences on many devices.

        Each chunk starts from the ground truth (IK) at its first frame, so the sequence needs ground truth,
        and a tracking failure in one chunk never reaches the next. Chunk c's trials draw from
        ``fold_in(key(seed), c)``. The result holds the tracked frames (every frame but the chunk starts,
        listed in ``frames``) in frame order, as :meth:`run`'s does.
        """
        from tqdm.auto import tqdm

        stop = seq.n_frames if stop is None else stop
        n = stop - start
        if not 1 <= chunks <= n // 2:
            raise ValueError(f"chunks must be between 1 and {n // 2} for {n} frames, got {chunks}")
        bounds = np.linspace(start, stop, chunks + 1).round().astype(int)
        firsts, length = bounds[:-1], int(np.max(np.diff(bounds)))
        key = jax.random.key(seed)
        states = jax.tree.map(
            lambda *a: jnp.stack(a),
            *[
                self.init(self.pose_from_ground_truth(seq, int(f)), trials, key=jax.random.fold_in(key, c))
                for c, f in enumerate(firsts)
            ],
        )
        mesh = trial_mesh(chunks, devices)
        if mesh is not None:  # placed as the program returns it (chunks over the devices): one compilation
            states = jax.device_put(states, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec(TRIAL_AXIS)))
        per_chunk: list[list] = [[] for _ in range(chunks)]
        seconds, cache = [], {}
        for i in tqdm(
            range(1, length), desc=f"{self.config.method} {seq.name} ×{chunks}", disable=not progress, unit="step"
        ):
            # a chunk that has ended re-tracks its last frame (results dropped below)
            frame = [min(int(f) + i, int(b) - 1) for f, b in zip(firsts, bounds[1:])]
            cache = {f: cache[f] if f in cache else self.observations(seq, f) for f in set(frame)}
            obs = jax.tree.map(lambda *a: jnp.stack(a), *[cache[f] for f in frame])
            t0 = time.perf_counter()
            states, rec = frame_program(self.problem(obs), self.params, states, self.config, mesh, chunked=True)
            rec = _host(rec)
            seconds.append(time.perf_counter() - t0)
            for c in range(chunks):
                if firsts[c] + i < bounds[c + 1]:
                    per_chunk[c].append(FrameRecord(*(a[c] for a in rec)))
        records, secs, frames = [], [], []
        for c in range(chunks):
            records += per_chunk[c]
            secs += seconds[: len(per_chunk[c])]
            frames += list(range(int(firsts[c]) + 1, int(bounds[c + 1])))
        return TrackResult.from_records(records, secs, np.asarray(frames))
