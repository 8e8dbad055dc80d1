"""The two simulated LfD tasks end to end: demonstrate, learn, execute, score (Huang & Bajcsy 2020, V-VI).

Each task runs

1. **demonstrations** by a scripted teacher (:mod:`~contacthmm.lfd_tasks.teacher`) in the
   kinematic world (:mod:`~contacthmm.lfd_tasks.world`), recording at 5 Hz the sensor input
   ``S_t`` (tactile features in the world frame) and the commanded velocity ``A_t`` (6,);
2. **learning**: a :class:`~contacthmm.lfd.GaussianHMM` on ``[S, A]`` (min-max normalised,
   k-means initialised, Baum-Welch);
3. **execution**: GMRa policy rollouts (``policy.step(S_t) -> A_t``) on unseen scenes, and
   the paper's limitation -- starts far from the demonstrated region -- reported apart;
4. **scoring** with ground truth.

Task settings (``EDGE_*`` and ``MIXED_*`` constants below) follow the paper: 6 edge-following
demonstrations on straight pipes, a 2-state HMM on ``S = [lambda_1..3, e_1]`` (6-D), execution
on a bent tube; 10 pushing demonstrations over 8 capsules plus 10 turning demonstrations on
the prism, a 4-state HMM on ``S = [c, lambda, e_1]`` (9-D), 10 unseen scenes (5 of each).

Success criteria
    Edge following: the sensor is in contact on at least :data:`EDGE_CONTACT_FRACTION` of
    the steps after the first contact, and the palm reaches the last
    :data:`~contacthmm.lfd_tasks.scenes.EDGE_END_MARGIN` of the pipe or tube.
    Capsule: it fell off the table edge into the bin (through the corridor: its walls run to
    the edge and the bin is exactly as wide).  Prism: at the end of the rollout its long axis
    is within :data:`PRISM_SUCCESS_DEG` of parallel to the table edge.

Rollout length
    At most :data:`ROLLOUT_BUDGET` times the teacher's time for the job.  The edge-following
    rollout ends when the palm reaches the tube's end (ground truth, unseen by the policy), a
    capsule rollout ``POST_STEPS`` steps after the capsule fell; a prism rollout runs the
    whole budget and is scored on its final pose.

Sign convention
    ``signs`` (default :data:`~contacthmm.lfd_tasks.world.DEFAULT_SIGNS`, ``"continuous"``)
    is the sign convention of the principal vectors in every demonstration and rollout;
    ``signs="paper"`` replicates the paper exactly (docs/lfd-generalisation.md).

Unseen tubes
    ``run_edge_following(..., shapes=True)`` also runs the teacher and the learned policy on
    every tube of :data:`~contacthmm.lfd_tasks.scenes.UNSEEN_TUBES` (sharp bends both ways,
    an S-curve, a hump, a 3-D curve, another diameter), scored like the bent tube; a shape
    counts for the policy only where the teacher succeeds on it.

Random streams: ``seed`` feeds a :class:`numpy.random.SeedSequence` whose children drive the
demonstration scenes and sensor noise, the HMM fit, the unseen scenes, the far starts and the
unseen tubes separately, so that e.g. adding far starts does not change the unseen scenes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from contacthmm.errors import DataError
from contacthmm.data.demo_format import TASK_RECORD_ARRAYS
from contacthmm.lfd import GaussianHMM
from contacthmm.lfd_tasks import scenes
from contacthmm.tactile.cloud_features import EDGE_FOLLOWING_SPEC, MANIPULATION_SPEC, SIGN_CONVENTIONS, feature_names
from contacthmm.tactile.sensor import SoftTactileSensor
from contacthmm.lfd_tasks.teacher import (
    POST_STEPS,
    V_SLIDE,
    EdgeFollowingTeacher,
    teacher_for,
    wrap_half_turn,
)
from contacthmm.lfd_tasks.world import DEFAULT_SIGNS, DT, World

#: Edge following: HMM states, demonstrations (one per pipe of scenes.EDGE_DEMO_POSES).
EDGE_N_STATES = 2
#: Fraction of the steps after first contact that must be in contact.
EDGE_CONTACT_FRACTION = 0.95
#: Mixed manipulation: HMM states, pushing and turning demonstrations, unseen scenes per kind,
#: far starts per kind.
MIXED_N_STATES = 4
MIXED_N_PUSH_DEMOS = 10
MIXED_N_TURN_DEMOS = 10
MIXED_N_EXEC_PER_KIND = 5
MIXED_N_FAR_PER_KIND = 5
#: Largest final misalignment (deg) of a successful prism rollout.
PRISM_SUCCESS_DEG = 10.0
#: Baum-Welch restarts (the best log-likelihood is kept), EM iterations, and the relative
#: log-likelihood change that counts as converged (tighter than the class default: the
#: log-likelihoods here are ~1e5 and the tactile clusters separate after a few iterations).
HMM_N_INIT = 3
HMM_MAX_ITER = 200
HMM_TOL = 1e-6
#: Rollout budget: this many times the teacher's time for the same job (edge following: the
#: tube's length at V_SLIDE; mixed: the longest demonstration).
ROLLOUT_BUDGET = 1.5
#: Safety cap on the steps of one demonstration.
MAX_DEMO_STEPS = 400

#: Velocity output names, world frame.
ACTION_NAMES = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")

__all__ = [
    "EDGE_N_STATES",
    "EDGE_CONTACT_FRACTION",
    "MIXED_N_STATES",
    "PRISM_SUCCESS_DEG",
    "ACTION_NAMES",
    "Episode",
    "TaskResult",
    "run_episode",
    "run_edge_following",
    "run_mixed",
    "run_shapes",
    "ShapeRun",
    "edge_success",
]


# --------------------------------------------------------------------------------------------
# records
# --------------------------------------------------------------------------------------------


@dataclass
class Episode:
    """One demonstration or policy rollout, sampled at 5 Hz (T steps).

    Attributes
    ----------
    role : str
        ``"demo"``, ``"exec"`` (unseen scene) or ``"far"`` (far start).
    kind : str
        ``"pipe"``, ``"tube"``, ``"capsule"`` or ``"prism"``.
    S : ndarray (T, D)
        Sensor input (the task's feature spec).
    A : ndarray (T, 6)
        Velocity command ``[v, omega]`` (world frame) given after reading ``S[t]``.
    position : ndarray (T, 3)
        End-effector (membrane centre) position when ``S[t]`` was read.
    yaw : ndarray (T,)
    centroid, variances, e1 : ndarray (T, 3)
        The features (world frame), whatever the spec.
    in_contact : ndarray of bool (T,)
    indentation : ndarray (T,)
        Ground-truth indentation (m) into the task's object.
    object_pose : ndarray (T, 3)
        (x, y, yaw) of the table object (NaN once fallen / for pipes).
    phase : list of str
        Teacher phase of every step (demonstrations only; empty for rollouts).
    weights : ndarray (T, K) or None
        GMRa weights h_i(S_t) of a rollout (eq. 17).
    success : bool
    metrics : dict
        Task metrics (contact fraction, end reached, in bin, final angle, ...).
    scene : dict
        Scene description (object sizes, start pose, ...).
    """

    role: str
    kind: str
    S: np.ndarray
    A: np.ndarray
    position: np.ndarray
    yaw: np.ndarray
    centroid: np.ndarray
    variances: np.ndarray
    e1: np.ndarray
    in_contact: np.ndarray
    indentation: np.ndarray
    object_pose: np.ndarray
    phase: list = field(default_factory=list)
    weights: np.ndarray | None = None
    success: bool = False
    metrics: dict = field(default_factory=dict)
    scene: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.S.shape[0])

    @property
    def observations(self) -> np.ndarray:
        """``[S, A]`` (T, D + 6): one HMM training sequence."""
        return np.hstack([self.S, self.A])


@dataclass
class TaskResult:
    """Everything one task run produced.

    Attributes
    ----------
    task : str
        ``"edge-following"`` or ``"mixed"``.
    seed : int
    spec : tuple of str
        Feature spec of S.
    input_names, output_names : tuple of str
    model : GaussianHMM
    demos, rollouts, far_rollouts : list of Episode
    scene_objects : dict
        Geometry for figures (pipes / tube axes, or the table layout).
    settings : dict
        The task's settings, for the report.
    timings : dict
        Seconds spent demonstrating, fitting, executing, and in total.
    signs : str
        Sign convention of the principal vectors (``"continuous"`` or ``"paper"``).
    shapes : list of ShapeRun
        Teacher and policy on the unseen tubes (edge following with ``shapes=True``; else empty).
    """

    task: str
    seed: int
    spec: tuple
    input_names: tuple
    output_names: tuple
    model: GaussianHMM
    demos: list
    rollouts: list
    far_rollouts: list
    scene_objects: dict
    settings: dict
    timings: dict = field(default_factory=dict)
    signs: str = DEFAULT_SIGNS
    shapes: list = field(default_factory=list)

    @property
    def input_dims(self) -> list[int]:
        return list(range(len(self.input_names)))

    def counts(self, episodes) -> dict:
        """{kind: (successes, total)} over ``episodes``."""
        out: dict[str, list[int]] = {}
        for e in episodes:
            c = out.setdefault(e.kind, [0, 0])
            c[0] += int(e.success)
            c[1] += 1
        return {k: (v[0], v[1]) for k, v in out.items()}

    def success_rows(self) -> list[dict]:
        """Rows of the success table: role, kind, successes, total, what the paper reports."""
        rows = []
        for role, eps in (("demo", self.demos), ("exec", self.rollouts), ("far", self.far_rollouts)):
            for kind, (ok, n) in self.counts(eps).items():
                rows.append({"role": role, "episodes": ROLE_NAMES[role], "kind": kind, "successes": ok, "total": n,
                             "paper": PAPER_RESULTS.get((self.task, role, kind), "")})
        return rows


    def shape_rows(self) -> list[dict]:
        """Rows of the unseen tubes' table: shape, whether it counts (teacher succeeded), the policy's
        success and metrics (empty without shapes)."""
        return [{"shape": r.name, "teacher_success": bool(r.teacher.success), "policy_success": bool(r.policy.success),
                 "counts": r.counts, "contact_fraction": round(r.policy.metrics["contact_fraction"], 4),
                 "reached_end": bool(r.policy.metrics["reached_end"]),
                 "final_arc_m": round(r.policy.metrics["final_arc"], 4), "length_m": round(r.tube.length, 4),
                 "steps": r.policy.metrics["steps"], "signs": self.signs} for r in self.shapes]


#: How the success table names the episode roles.
ROLE_NAMES = {"demo": "teacher, own demonstrations", "exec": "policy, unseen scenes",
              "far": "policy, far starts (limitation)"}
#: What the paper reports, per (task, role, kind).
PAPER_RESULTS = {
    ("edge-following", "exec", "tube"): "success (bent gas connector)",
    ("mixed", "exec", "capsule"): "5/5",
    ("mixed", "exec", "prism"): "5/5",
    ("mixed", "far", "capsule"): "failed (count not given)",
    ("mixed", "far", "prism"): "not reported",
}


# --------------------------------------------------------------------------------------------
# running an episode
# --------------------------------------------------------------------------------------------


def run_episode(world: World, spec, act, *, max_steps: int, done=None, solid=None, role: str = "demo",
                kind: str = "", teacher=None, policy=None) -> Episode:
    """Run one episode: read S_t, choose A_t, step the world, until ``done`` or ``max_steps``.

    Parameters
    ----------
    world : World
    spec : sequence of str
        Feature spec of S.
    act : callable (world, S_t) -> (6,)
        The controller: a teacher (which reads the world) or a policy (which reads S_t only).
    max_steps : int
        Most steps recorded.
    done : callable (world) -> bool, optional
        Checked after every recorded step (before the world moves); ends the episode.
    solid : Primitive or TableObject, optional
        Whose indentation to record (default: the first table object, or the deepest solid).
    teacher : object, optional
        Whose ``phase`` to record per step.
    policy : GMRaPolicy, optional
        Whose weights ``weights_`` to record per step.

    Returns
    -------
    Episode
        With ``success`` False and empty ``metrics`` (the task scores it).
    """
    rec = {k: [] for k in ("S", "A", "position", "yaw", "centroid", "variances", "e1", "contact", "depth", "obj",
                           "phase", "weights")}
    if solid is None and world.objects:
        solid = world.objects[0]
    for _ in range(int(max_steps)):
        s = world.read_features(spec)
        f = world.last_features
        a = np.asarray(act(world, s), dtype=np.float64)
        rec["S"].append(s)
        rec["A"].append(a)
        rec["position"].append(world.position.copy())
        rec["yaw"].append(world.yaw)
        rec["centroid"].append(f.centroid)
        rec["variances"].append(f.variances)
        rec["e1"].append(f.e1)
        rec["contact"].append(f.in_contact)
        rec["depth"].append(world.indentation(solid))
        o = world.objects[0] if world.objects else None
        rec["obj"].append(o.pose2 if o is not None and not o.fallen else np.full(3, np.nan))
        if teacher is not None:
            rec["phase"].append(teacher.phase)
        if policy is not None:
            rec["weights"].append(policy.weights_.copy())
        if done is not None and done(world):
            break
        world.step(a)
    return Episode(role=role, kind=kind, S=np.array(rec["S"]), A=np.array(rec["A"]),
                   position=np.array(rec["position"]), yaw=np.array(rec["yaw"]), centroid=np.array(rec["centroid"]),
                   variances=np.array(rec["variances"]), e1=np.array(rec["e1"]),
                   in_contact=np.array(rec["contact"], dtype=bool), indentation=np.array(rec["depth"]),
                   object_pose=np.array(rec["obj"]), phase=rec["phase"],
                   weights=np.array(rec["weights"]) if rec["weights"] else None)


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="episode", leave=False)


def _tick(bar, label: str = "") -> None:
    if bar is not None:
        if label:
            bar.set_postfix_str(label, refresh=False)
        bar.update(1)


def _streams(seed):
    try:
        ss = np.random.SeedSequence(int(seed))
    except (TypeError, ValueError):
        raise DataError(f"seed must be a non-negative integer, got {seed!r}") from None
    demo, fit, exe, far, _shapes = ss.spawn(5)  # children are fixed by their index: adding one changes none
    return (np.random.default_rng(demo), int(np.random.default_rng(fit).integers(2**31 - 1)),
            np.random.default_rng(exe), np.random.default_rng(far))


def _shape_rng(seed) -> np.random.Generator:
    """The unseen tubes' stream: the fifth child of the run seed (see :func:`_streams`)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed)).spawn(5)[4])


def _as_task_signs(signs) -> str:
    if not isinstance(signs, str) or signs not in SIGN_CONVENTIONS:
        raise DataError(f"signs must be one of {list(SIGN_CONVENTIONS)}, got {signs!r}")
    return signs


def _fit(episodes, n_states: int, random_state: int) -> GaussianHMM:
    return GaussianHMM(n_states, n_init=HMM_N_INIT, max_iter=HMM_MAX_ITER, tol=HMM_TOL,
                       random_state=random_state).fit(
        [e.observations for e in episodes])


# --------------------------------------------------------------------------------------------
# edge following
# --------------------------------------------------------------------------------------------


def edge_success(ep: Episode, pipe: scenes.PipeScene) -> None:
    """Score an edge-following episode in place (module docstring): sets ``metrics`` and ``success``.

    ``contact_fraction`` is the share of steps from the first contact on (to the end of the
    episode) with the sensor in contact; ``reached_end`` whether the palm came above the
    pipe's last ``EDGE_END_MARGIN``; ``final_arc`` the arc length (m) reached.
    """
    idx = np.flatnonzero(ep.in_contact)
    frac = float(ep.in_contact[idx[0]:].mean()) if idx.size else 0.0
    arcs = np.array([pipe.project(p)[0] for p in ep.position])
    reached = bool(arcs.max() >= pipe.length - scenes.EDGE_END_MARGIN) if len(arcs) else False
    ep.metrics.update(contact_fraction=frac, reached_end=reached, final_arc=float(arcs.max()) if len(arcs) else 0.0,
                      length=pipe.length, steps=len(ep), first_contact_step=int(idx[0]) if idx.size else -1)
    ep.success = bool(reached and frac >= EDGE_CONTACT_FRACTION)


def run_edge_following(seed: int = 0, out_dir=None, *, sensor=None, progress: bool = False,
                       signs: str = DEFAULT_SIGNS, shapes: bool = False) -> TaskResult:
    """Edge following (seed Section V): 6 straight-pipe demonstrations, a 2-state HMM on
    ``[lambda, e_1]``, execution on the bent tube.

    Parameters
    ----------
    seed : int
        Run seed (pipe jitter, start heights, sensor noise, HMM initialisation).
    out_dir : str or path, optional
        If given, write every output there (:func:`save_result`).
    sensor : object, optional
        A sensor for every world (default :class:`SoftTactileSensor`); anything with
        ``reference()`` and ``read(objects, pose, rng=...)``.
    progress : bool
        Show a tqdm bar over the episodes.
    signs : {"continuous", "paper"}
        Sign convention of the principal vectors in every episode (module docstring).
    shapes : bool
        Also run the teacher and the policy on the unseen tubes (:func:`run_shapes`), into
        ``result.shapes``.

    Returns
    -------
    TaskResult
    """
    t0 = time.perf_counter()
    signs = _as_task_signs(signs)
    demo_rng, fit_seed, exe_rng, _ = _streams(seed)
    sensor = SoftTactileSensor() if sensor is None else sensor
    spec = EDGE_FOLLOWING_SPEC
    pipes = scenes.edge_demo_pipes(demo_rng)
    tube = scenes.bent_tube()
    bar = _progress(len(pipes) + 1, progress, "edge following")
    demos = []
    for pipe in pipes:
        gap = scenes.random_edge_gap(demo_rng)
        world = scenes.edge_world(pipe, scenes.start_above(pipe, gap), sensor=sensor, seed=demo_rng, signs=signs)
        teacher = EdgeFollowingTeacher(pipe)
        ep = run_episode(world, spec, lambda w, s: teacher.act(w), max_steps=MAX_DEMO_STEPS, done=teacher.done,
                         solid=pipe.solid, role="demo", kind="pipe", teacher=teacher)
        ep.scene = {"name": pipe.name, "start_gap": gap, "axis": pipe.axis}
        edge_success(ep, pipe)
        demos.append(ep)
        _tick(bar, pipe.name)
    t_demo = time.perf_counter()
    model = _fit(demos, EDGE_N_STATES, fit_seed)
    t_fit = time.perf_counter()
    policy = model.policy(list(range(len(feature_names(spec)))))
    policy.reset()
    gap = float(np.mean(scenes.EDGE_START_GAP))
    world = scenes.edge_world(tube, scenes.start_above(tube, gap), sensor=sensor, seed=exe_rng, signs=signs)
    budget = _edge_budget(tube)
    ep = _edge_rollout(world, tube, policy, budget, "exec", "tube")
    ep.scene = {"name": tube.name, "start_gap": gap, "axis": tube.axis}
    _tick(bar, tube.name)
    if bar is not None:
        bar.close()
    t_end = time.perf_counter()
    result = TaskResult(
        task="edge-following", seed=int(seed), spec=spec, input_names=feature_names(spec), output_names=ACTION_NAMES,
        model=model, demos=demos, rollouts=[ep], far_rollouts=[],
        scene_objects={"pipes": [p.axis for p in pipes], "tube": tube.axis, "pipe_radius": scenes.PIPE_RADIUS},
        settings={"demonstrations (straight 0.5-inch pipes)": len(demos), "HMM states": EDGE_N_STATES,
                  "input": "S = [lambda_1..3, e_1] (6-D)", "output": "A = [v, omega] (6-D, world frame)",
                  "control rate (Hz)": 1.0 / DT, "contact required after first contact": EDGE_CONTACT_FRACTION,
                  "rollout budget (steps)": budget, "bent tube length (m)": round(tube.length, 3),
                  "sliding speed of the teacher (m/s)": V_SLIDE, "sign convention of the principal vectors": signs},
        timings={"demonstrations_s": t_demo - t0, "fit_s": t_fit - t_demo, "execution_s": t_end - t_fit,
                 "total_s": t_end - t0},
        signs=signs,
    )
    if shapes:
        result.shapes = run_shapes(result, sensor=sensor, progress=progress)
        result.timings["shapes_s"] = time.perf_counter() - t_end
        result.timings["total_s"] = time.perf_counter() - t0
    if out_dir is not None:
        save_result(result, out_dir)
    return result


def _edge_budget(tube: scenes.PipeScene) -> int:
    return int(np.ceil(ROLLOUT_BUDGET * tube.length / (V_SLIDE * DT)))


def _edge_rollout(world: World, tube: scenes.PipeScene, policy, budget: int, role: str, kind: str) -> Episode:
    """One scored policy rollout on a pipe or tube, stopped at its end (ground truth the policy never sees)."""
    policy.reset()
    end_done = EdgeFollowingTeacher(tube).done
    ep = run_episode(world, EDGE_FOLLOWING_SPEC, lambda w, s: policy.step(s), max_steps=budget, done=end_done,
                     solid=tube.solid, role=role, kind=kind, policy=policy)
    edge_success(ep, tube)
    return ep


@dataclass
class ShapeRun:
    """The teacher and the learned policy on one unseen tube.

    Attributes
    ----------
    name : str
        Key of :data:`~contacthmm.lfd_tasks.scenes.UNSEEN_TUBES`.
    tube : PipeScene
    teacher, policy : Episode
        Both from the same start (gap and sensor noise stream); ``role`` ``"teacher"`` /
        ``"shape"``.
    """

    name: str
    tube: scenes.PipeScene
    teacher: Episode
    policy: Episode

    @property
    def counts(self) -> bool:
        """Whether the shape counts: the teacher succeeded on it."""
        return bool(self.teacher.success)


def run_shapes(result: TaskResult, names=None, *, sensor=None, progress: bool = False) -> list[ShapeRun]:
    """Run the teacher and ``result``'s learned edge-following policy on the unseen tubes.

    Each tube gets one start (a gap in ``EDGE_START_GAP`` drawn from the run seed's fifth
    stream) shared by the teacher and the policy, the sign convention of ``result``, the
    bent tube's rollout budget rule and its success criterion.

    Parameters
    ----------
    result : TaskResult
        An edge-following result (its model and ``signs``).
    names : sequence of str, optional
        Keys of :data:`~contacthmm.lfd_tasks.scenes.UNSEEN_TUBES` (default: all).
    sensor : object, optional
        As :func:`run_edge_following`.
    progress : bool

    Returns
    -------
    list of ShapeRun
    """
    if result.task != "edge-following":
        raise DataError(f"unseen tubes are an edge-following test; this result is of the {result.task!r} task")
    tubes = scenes.unseen_tubes(names)
    rng = _shape_rng(result.seed)
    sensor = SoftTactileSensor() if sensor is None else sensor
    policy = result.model.policy(result.input_dims)
    bar = _progress(2 * len(tubes), progress, "unseen tubes")
    out = []
    for tube in tubes:
        gap = scenes.random_edge_gap(rng)
        noise = int(rng.integers(2**31 - 1))
        start = scenes.start_above(tube, gap)
        budget = _edge_budget(tube)
        teacher = EdgeFollowingTeacher(tube)
        world = scenes.edge_world(tube, start, sensor=sensor, seed=noise, signs=result.signs)
        t_ep = run_episode(world, EDGE_FOLLOWING_SPEC, lambda w, s: teacher.act(w), max_steps=budget,
                           done=teacher.done, solid=tube.solid, role="teacher", kind=tube.name, teacher=teacher)
        edge_success(t_ep, tube)
        _tick(bar, f"teacher {tube.name}")
        world = scenes.edge_world(tube, start, sensor=sensor, seed=noise, signs=result.signs)
        p_ep = _edge_rollout(world, tube, policy, budget, "shape", tube.name)
        _tick(bar, f"policy {tube.name}")
        for ep in (t_ep, p_ep):
            ep.scene = {"name": tube.name, "start_gap": gap, "axis": tube.axis}
        out.append(ShapeRun(tube.name, tube, t_ep, p_ep))
    if bar is not None:
        bar.close()
    return out


# --------------------------------------------------------------------------------------------
# mixed manipulation
# --------------------------------------------------------------------------------------------


def _score_mixed(ep: Episode, world: World) -> None:
    obj = world.objects[0]
    if obj.kind == "capsule":
        ep.metrics.update(fallen=bool(obj.fallen), in_bin=bool(obj.in_bin), wall_hits=int(obj.wall_hits),
                          fall_x=float(obj.fall_point[0]) if obj.fall_point is not None else float("nan"))
        ep.success = bool(obj.in_bin)
    else:
        err = float(np.degrees(abs(wrap_half_turn(obj.yaw))))
        ep.metrics.update(final_angle_deg=err, start_angle_deg=float(np.degrees(abs(wrap_half_turn(
            ep.scene["yaw"])))))
        ep.success = err <= PRISM_SUCCESS_DEG
    ep.metrics["steps"] = len(ep)


def _make_object(kind: str, rng: np.random.Generator, region, capsule_size=None, yaw=None):
    x, y, random_yaw = scenes.random_object_pose(kind, rng, region)
    yaw = random_yaw if yaw is None else float(yaw)
    if kind == "prism":
        return scenes.prism(x, y, yaw), {"kind": kind, "x": x, "y": y, "yaw": yaw}
    if capsule_size is None:
        capsule_size = (rng.uniform(*scenes.CAPSULE_DIAMETER_RANGE), rng.uniform(*scenes.CAPSULE_BODY_LENGTHS))
    d, body = capsule_size
    return scenes.capsule(d, x, y, yaw, body), {"kind": kind, "x": x, "y": y, "yaw": yaw, "diameter": d,
                                                "body_length": body}


def run_mixed(seed: int = 0, out_dir=None, *, sensor=None, progress: bool = False,
              signs: str = DEFAULT_SIGNS) -> TaskResult:
    """Mixed manipulation (seed Section VI): 10 pushing + 10 turning demonstrations, a 4-state
    HMM on ``[c, lambda, e_1]``, 5 + 5 unseen scenes in the demonstrated region, and 5 + 5 far
    starts on the opposite side of the table (the paper's limitation).

    Parameters are those of :func:`run_edge_following` (without ``shapes``).

    Returns
    -------
    TaskResult
    """
    t0 = time.perf_counter()
    signs = _as_task_signs(signs)
    demo_rng, fit_seed, exe_rng, far_rng = _streams(seed)
    sensor = SoftTactileSensor() if sensor is None else sensor
    spec = MANIPULATION_SPEC
    n_total = MIXED_N_PUSH_DEMOS + MIXED_N_TURN_DEMOS + 2 * MIXED_N_EXEC_PER_KIND + 2 * MIXED_N_FAR_PER_KIND
    bar = _progress(n_total, progress, "mixed manipulation")
    demos = []
    kinds = ["capsule"] * MIXED_N_PUSH_DEMOS + ["prism"] * MIXED_N_TURN_DEMOS
    headings = np.concatenate([scenes.demo_headings("capsule", MIXED_N_PUSH_DEMOS, demo_rng),
                               scenes.demo_headings("prism", MIXED_N_TURN_DEMOS, demo_rng)])
    for i, kind in enumerate(kinds):
        size = scenes.DEMO_CAPSULES[i % len(scenes.DEMO_CAPSULES)] if kind == "capsule" else None
        obj, desc = _make_object(kind, demo_rng, scenes.DEMO_REGION, size, headings[i])
        world = scenes.table_world(obj, scenes.random_start(obj, demo_rng), sensor=sensor, seed=demo_rng,
                                   signs=signs)
        teacher = teacher_for(world)
        ep = run_episode(world, spec, lambda w, s, t=teacher: t.act(w), max_steps=MAX_DEMO_STEPS, done=teacher.done,
                         role="demo", kind=kind, teacher=teacher)
        ep.scene = desc
        _score_mixed(ep, world)
        demos.append(ep)
        _tick(bar, f"demo {kind}")
    t_demo = time.perf_counter()
    model = _fit(demos, MIXED_N_STATES, fit_seed)
    t_fit = time.perf_counter()
    policy = model.policy(list(range(len(feature_names(spec)))))
    budget = int(np.ceil(ROLLOUT_BUDGET * max(len(e) for e in demos)))

    def rollouts(rng, region, role, n_per_kind):
        out = []
        for kind in ["capsule", "prism"] * n_per_kind:
            obj, desc = _make_object(kind, rng, region)
            world = scenes.table_world(obj, scenes.random_start(obj, rng), sensor=sensor, seed=rng, signs=signs)
            policy.reset()
            after = [0]

            def done(w, after=after):
                # a capsule's outcome is settled once it fell; keep POST_STEPS more steps
                if w.objects[0].fallen:
                    after[0] += 1
                return after[0] > POST_STEPS

            ep = run_episode(world, spec, lambda w, s: policy.step(s), max_steps=budget, done=done, role=role,
                             kind=kind, policy=policy)
            ep.scene = desc
            _score_mixed(ep, world)
            out.append(ep)
            _tick(bar, f"{role} {kind}")
        return out

    execs = rollouts(exe_rng, scenes.DEMO_REGION, "exec", MIXED_N_EXEC_PER_KIND)
    fars = rollouts(far_rng, scenes.FAR_REGION, "far", MIXED_N_FAR_PER_KIND)
    if bar is not None:
        bar.close()
    t_end = time.perf_counter()
    result = TaskResult(
        task="mixed", seed=int(seed), spec=spec, input_names=feature_names(spec), output_names=ACTION_NAMES,
        model=model, demos=demos, rollouts=execs, far_rollouts=fars,
        scene_objects={"table": scenes.TABLE, "walls": scenes.corridor_walls(), "bin": scenes.BIN,
                       "demo_region": scenes.DEMO_REGION, "far_region": scenes.FAR_REGION},
        settings={"pushing demonstrations": MIXED_N_PUSH_DEMOS, "turning demonstrations": MIXED_N_TURN_DEMOS,
                  "demonstration capsules, diameter x body length (cm)": ", ".join(
                      f"{100 * d:.2f} x {100 * b:.2f}" for d, b in scenes.DEMO_CAPSULES),
                  "prism (cm)": " x ".join(f"{100 * v:g}" for v in scenes.PRISM_SIZE),
                  "HMM states": MIXED_N_STATES, "input": "S = [c, lambda_1..3, e_1] (9-D)",
                  "output": "A = [v, omega] (6-D, world frame)", "control rate (Hz)": 1.0 / DT,
                  "unseen scenes (capsules + prisms)": 2 * MIXED_N_EXEC_PER_KIND,
                  "far starts (capsules + prisms)": 2 * MIXED_N_FAR_PER_KIND,
                  "demonstrated region x, y (m)": _rect_text(scenes.DEMO_REGION),
                  "far region x, y (m)": _rect_text(scenes.FAR_REGION),
                  "corridor: centre x, inner width, from y (m)": f"{scenes.CORRIDOR_X}, "
                                                                 f"{2 * scenes.CORRIDOR_HALF_WIDTH}, "
                                                                 f"{scenes.CORRIDOR_Y0} to the edge",
                  "table edge y (m)": scenes.TABLE.y1,
                  "prism success: final misalignment at most (deg)": PRISM_SUCCESS_DEG,
                  "rollout budget (steps)": budget, "sign convention of the principal vectors": signs},
        timings={"demonstrations_s": t_demo - t0, "fit_s": t_fit - t_demo, "execution_s": t_end - t_fit,
                 "total_s": t_end - t0},
        signs=signs,
    )
    if out_dir is not None:
        save_result(result, out_dir)
    return result


def _rect_text(r) -> str:
    return f"[{r.x0:.2f}, {r.x1:.2f}] x [{r.y0:.2f}, {r.y1:.2f}]"


# --------------------------------------------------------------------------------------------
# outputs
# --------------------------------------------------------------------------------------------


def _stack(episodes) -> dict:
    """Concatenated episode arrays plus ``episode`` (index per step) and ``lengths``."""
    if not episodes:
        return {}
    keys = ("S", "A") + tuple(k for k in TASK_RECORD_ARRAYS if k not in ("episode", "weights"))
    out = {k: np.concatenate([getattr(e, k) for e in episodes]) for k in keys}
    out["lengths"] = np.array([len(e) for e in episodes])
    out["episode"] = np.repeat(np.arange(len(episodes)), out["lengths"])
    out["success"] = np.array([e.success for e in episodes])
    out["kind"] = np.array([e.kind for e in episodes])
    out["role"] = np.array([e.role for e in episodes])
    if all(e.weights is not None for e in episodes):
        out["weights"] = np.concatenate([e.weights for e in episodes])
    if all(e.phase for e in episodes):
        out["phase"] = np.array([p for e in episodes for p in e.phase])
    return out


#: Glob patterns of every file :func:`save_result` writes: an existing output folder holding only
#: such names (an earlier run) is replaced as a whole; one holding anything else is refused.
OUTPUT_NAMES = ("demonstrations.npz", "rollouts.npz", "model.json", "success.csv", "shapes.csv", "fig*.png",
                "REPORT.md")


def save_result(result: TaskResult, out_dir) -> list:
    """Write a task's outputs into ``out_dir``, all-or-nothing.

    Files: ``demonstrations.npz``, ``rollouts.npz`` (unseen scenes and far starts),
    ``model.json``, ``success.csv``, with the unseen tubes ``shapes.csv`` (one row per tube:
    :meth:`TaskResult.shape_rows`), the figures (``fig*.png``) and ``REPORT.md``.  They are
    written into a fresh temporary folder beside ``out_dir`` that becomes ``out_dir`` at the end
    (:func:`contacthmm.atomic.staged_folder`): the parent must exist; an existing ``out_dir``
    holding only :data:`OUTPUT_NAMES` (an earlier run) is replaced as a whole, one holding other
    files is refused; a failure leaves ``out_dir`` as it was.

    Returns
    -------
    list of pathlib.Path
        The files written (under ``out_dir``).
    """
    from pathlib import Path

    from contacthmm.atomic import staged_folder

    out = Path(out_dir)
    with staged_folder(out, replaces=OUTPUT_NAMES) as tmp:
        files = _write_result(result, tmp)
    return [out / f.relative_to(tmp) for f in files]


def _write_result(result: TaskResult, out) -> list:
    import csv

    from contacthmm.atomic import atomic_open, atomic_path
    from contacthmm.lfd_tasks.figures import make_figures
    from contacthmm.lfd_tasks.report import write_report

    files = []
    for name, eps in (("demonstrations.npz", result.demos), ("rollouts.npz", result.rollouts + result.far_rollouts)):
        with atomic_path(out / name) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, input_names=np.array(result.input_names),
                                    output_names=np.array(result.output_names), **_stack(eps))
        files.append(out / name)
    result.model.save(out / "model.json")
    files.append(out / "model.json")
    with atomic_open(out / "success.csv", "w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["role", "episodes", "kind", "successes", "total", "paper_result"])
        for r in result.success_rows():
            writer.writerow([r["role"], r["episodes"], r["kind"], r["successes"], r["total"], r["paper"]])
    files.append(out / "success.csv")
    if result.shapes:
        rows = result.shape_rows()
        with atomic_open(out / "shapes.csv", "w", encoding="utf-8", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        files.append(out / "shapes.csv")
    t = time.perf_counter()
    files += make_figures(result, out)
    result.timings["figures_s"] = time.perf_counter() - t
    files.append(write_report(result, out))
    return files
