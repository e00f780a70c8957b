r"""Obstacle scenarios on the simulated trunk, run in closed loop and judged by MuJoCo.

A :class:`Scenario` is a set of spheres with known paths and a reference for the end effector (rest, or the
main job's circle). :func:`run_scenario` runs it with one avoidance method
(:func:`~gnnmpc_lite.avoidance.obstacle_avoidance`): at every control step ``n`` the MuJoCo obstacles are set
to their path at :math:`t = n\,\Delta t` (the controller predicts them at :math:`(n + k)\,\Delta t`), the
controller acts, the plant steps and :class:`~gnnmpc_lite.sim.judge.ContactJudge` records contacts,
penetration and clearances. The obstacles collide with the trunk (``obstacle_contact=True``): without
avoidance they push it.

Scenario builders (straight horizontal paths at constant speed, :func:`crossing` and :func:`approach`):

* :func:`paper_scenarios` — the paper's two: a 15 mm sphere toward the middle node (node 1, disc 14), then
  through where the end effector rests; reference = rest (and, for information, through the middle node,
  which the trunk cannot reach far enough to avoid);
* :func:`circle_scenarios` — the 40 mm circle through a static sphere on the path, and through a sphere that
  crosses the path;
* :func:`random_scenarios` — from a fixed seed: radius 10-20 mm, speed 10-50 mm/s, aimed at a random node with a
  random offset, from a random horizontal direction.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ._checks import as_float_array
from .avoidance import obstacle_avoidance
from .obstacles import Obstacle

__all__ = ["Scenario", "ScenarioResult", "approach", "circle_scenarios", "crossing", "paper_scenarios", "random_scenarios",
           "run_scenario"]

#: Trunk disc radius (m): the body a node point stands for.
BODY_RADIUS = 0.025


@dataclass(frozen=True, eq=False)
class Scenario:
    """Spheres with paths (time since the run's start) and the end effector's reference.

    Parameters
    ----------
    name : str
    obstacles : tuple of Obstacle
    seconds : float
        Run length (s), settle included.
    reference : {"rest", "circle"}
        Hold the rest pose, or the 40 mm / 10 s circle (after ``settle`` seconds at its start).
    settle : float
        Seconds before the circle starts (ignored for ``"rest"``).
    """

    name: str
    obstacles: tuple
    seconds: float
    reference: str = "rest"
    settle: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if self.reference not in ("rest", "circle"):
            raise ValueError(f"`reference` must be 'rest' or 'circle', got {self.reference!r}")
        if not float(self.seconds) > 0:
            raise ValueError(f"`seconds` must be > 0, got {self.seconds}")


def crossing(aim, radius: float, speed: float, heading_deg: float = 0.0, *, lead: float = 0.05,
             t_pass: float | None = None) -> tuple[Obstacle, float]:
    r"""A sphere on a straight horizontal line through ``aim`` at constant ``speed``.

    :math:`o(t) = a + s\,(t - t_p)\,e`, :math:`e = (\cos\theta, \sin\theta, 0)`: it passes ``aim`` at ``t_pass``
    (default: when it has travelled ``lead + radius + BODY_RADIUS`` from its start).

    Returns
    -------
    Obstacle, float
        The sphere and the time (s) by which it is as far past ``aim`` as it started before it.
    """
    aim = as_float_array(aim, "aim", (3,))
    speed = float(speed)
    if not speed > 0:
        raise ValueError(f"`speed` must be > 0, got {speed}")
    th = np.deg2rad(heading_deg)
    e = np.array([np.cos(th), np.sin(th), 0.0])
    run_in = float(lead) + float(radius) + BODY_RADIUS
    t_p = run_in / speed if t_pass is None else float(t_pass)
    ob = Obstacle(aim - speed * t_p * e, radius, velocity=speed * e)
    return ob, t_p + run_in / speed


def approach(aim, radius: float, speed: float, heading_deg: float = 0.0, *, stop: float = 0.0,
             lead: float = 0.05, hold: float = 1.5) -> tuple[Obstacle, float]:
    r"""A sphere moving at ``speed`` along the horizontal heading toward ``aim`` that stops ``stop`` (m) short of
    it: :math:`o(t) = a - (d_0 - s \min(t, t_s))\,e` with :math:`d_0` = ``lead + radius + BODY_RADIUS``.

    Returns
    -------
    Obstacle, float
        The sphere (a ``path``) and the time (s) it stops plus ``hold``.
    """
    aim = as_float_array(aim, "aim", (3,))
    th = np.deg2rad(heading_deg)
    e = np.array([np.cos(th), np.sin(th), 0.0])
    d0 = float(lead) + float(radius) + BODY_RADIUS
    t_s = (d0 - float(stop)) / float(speed)

    def path(t):
        return aim - (d0 - float(speed) * np.minimum(t, t_s))[:, None] * e

    return Obstacle(None, radius, path=path), t_s + float(hold)


def paper_scenarios(rest_pose, radius: float = 0.015, speed: float = 0.03, offset: float = 0.005) -> list[Scenario]:
    """The paper's two, reference = rest, a sphere moving along ``+x`` (each a :class:`Scenario`):

    * toward the middle node (node 1, disc 14), stopping with its centre 30 mm from where that disc's centre
      rests (it would overlap the 25 mm disc by 10 mm: the trunk must deflect);
    * through where the end effector rests, ``offset`` (m) to the side (exactly head-on, the barrier's push has
      no sideways part and the trunk is driven ahead of the sphere instead of around it);
    * for information, through where the middle node rests: beyond the trunk's reach (disc 14 moves at most
      28 mm sideways with every tendon at its limit, 16 mm with the tip held at rest, and the sphere and
      disc need 40 mm), so every method must touch.
    """
    rest_pose = as_float_array(rest_pose, "rest_pose", (None, 6))
    ee = rest_pose.shape[0] - 1
    side = np.array([0.0, float(offset), 0.0])
    ob1, end1 = approach(rest_pose[1, :3] + side, radius, speed, 0.0, stop=0.03)
    ob2, end2 = crossing(rest_pose[ee, :3] + side, radius, speed, 0.0)
    ob3, end3 = crossing(rest_pose[1, :3] + side, radius, speed, 0.0)
    return [Scenario("paper: toward the middle node", (ob1,), end1),
            Scenario("paper: through the end effector", (ob2,), end2 + 0.5),
            Scenario("through the middle node (beyond reach)", (ob3,), end3 + 0.5)]


def circle_scenarios(rest_pose, *, seconds: float = 12.0, settle: float = 2.0) -> list[Scenario]:
    """The circle (40 mm, 10 s) through a static 12 mm sphere a quarter lap in, and through a 15 mm sphere
    crossing the path at 20 mm/s."""
    from .references import circle

    rest_pose = as_float_array(rest_pose, "rest_pose", (None, 6))
    ref = circle(0.04, 10.0, rest_pose=rest_pose, seconds=seconds, dt=0.01)
    quarter = ref.x[int(round(2.5 / 0.01)), -1, :3]
    static = Scenario("circle: static sphere", (Obstacle(quarter, 0.012),), settle + seconds, "circle", settle)
    half = ref.x[int(round(5.0 / 0.01)), -1, :3]  # crossed radially while the end effector passes
    ob, _ = crossing(half, 0.015, 0.02, 90.0, t_pass=settle + 5.0)
    moving = Scenario("circle: crossing sphere", (ob,), settle + seconds, "circle", settle)
    return [static, moving]


def random_scenarios(rest_pose, n: int = 20, seed: int = 0, *, offset: float = 0.02,
                     speed=(0.01, 0.05)) -> list[Scenario]:
    """``n`` scenarios from ``seed``: radius U(10, 20) mm, speed U(``speed``) m/s (default 10 to 50 mm/s), a
    random node's rest position plus a random offset (each axis U(-offset, offset)), heading U(0, 360) degrees,
    each a :func:`crossing` (reference = rest)."""
    rest_pose = as_float_array(rest_pose, "rest_pose", (None, 6))
    rng = np.random.default_rng(seed)
    out = []
    for j in range(int(n)):
        node = int(rng.integers(rest_pose.shape[0]))
        radius, v = rng.uniform(0.010, 0.020), rng.uniform(*speed)
        aim = rest_pose[node, :3] + rng.uniform(-offset, offset, 3)
        heading = rng.uniform(0.0, 360.0)
        ob, end = crossing(aim, radius, v, heading)
        out.append(Scenario(f"random {j}: node {node}, r {1e3 * radius:.0f} mm, {1e3 * v:.0f} mm/s, "
                            f"{heading:.0f} deg", (ob,), end + 0.5))
    return out


@dataclass(eq=False)
class ScenarioResult:
    """One judged run. ``t (T+1,)``, true node states ``x (T+1, M, 6)``, reference ``x_ref (T+1, M, 6)``,
    obstacle centres ``centres (T+1, K, 3)``, the judge's ``record``, ``timings`` (controller, per step),
    ``qp_failures``, ``frames`` ``{t: image (H, W, 3)}``, the ``method`` and the ``scenario``."""

    scenario: Scenario
    method: str
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    centres: np.ndarray
    record: object
    timings: dict
    qp_failures: int
    frames: dict = field(default_factory=dict)
    wall: float = 0.0

    @property
    def ee_deviation_mm(self) -> np.ndarray:
        """End-effector distance from its reference (mm) after the settle phase, shape (T',)."""
        s = int(round(self.scenario.settle / (self.t[1] - self.t[0]))) if self.scenario.reference == "circle" else 0
        return 1e3 * np.linalg.norm(self.x[s:, -1, :3] - self.x_ref[s:, -1, :3], axis=1)

    def summary(self) -> dict:
        """The judge's summary plus ``mean_ee_deviation_mm``, ``step_time_median_ms``, ``qp_failures``."""
        s = self.record.summary()
        s.update(mean_ee_deviation_mm=float(np.mean(self.ee_deviation_mm)),
                 step_time_median_ms=float(np.median(1e3 * self.timings["total"])), qp_failures=int(self.qp_failures))
        return s

    def plot_clearance(self, ax=None, label: str | None = None):
        """Clearance (mm, MuJoCo's) of every node and of the whole body vs time; returns the axes."""
        import matplotlib.pyplot as plt

        ax = plt.subplots(figsize=(6, 3))[1] if ax is None else ax
        c = self.record.node_clearance
        for i in range(c.shape[1]):
            ax.plot(self.t, 1e3 * c[:, i], lw=1.0, label=f"node {i}")
        ax.plot(self.t, 1e3 * self.record.body_clearance, "k--", lw=0.8, label="whole body")
        ax.axhline(0.0, color="C3", lw=0.8)
        ax.set_ylim(-15, 80)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("clearance [mm]")
        ax.set_title(label or f"{self.scenario.name} — {self.method}", fontsize=9)
        ax.grid(alpha=0.3)
        return ax


class _Plants:
    """One contact-enabled ``TrunkSim`` per obstacle count, reused across runs (compiling costs ~0.3 s)."""

    def __init__(self):
        self._sims = {}

    def get(self, k: int):
        from .sim.trunk import TrunkSim

        if k not in self._sims:
            sim = TrunkSim(obstacles=k, obstacle_contact=True)
            self._sims[k] = (sim, sim.obstacles())  # parked positions and radii
        return self._sims[k]


PLANTS = _Plants()


def run_scenario(model, scenario: Scenario, method: str = "barrier", *, frames_at=(), frame_size=(480, 360),
                 camera=None, **params) -> ScenarioResult:
    r"""Run ``scenario`` on the contact-enabled trunk with ``method`` and let MuJoCo judge (module docstring).

    Parameters
    ----------
    model : GNNDynamics
        The trunk model (``data/trunk_gnn.npz``).
    scenario : Scenario
    method : {"none", "barrier", "halfspace", "both"}
    frames_at : sequence of float
        Times (s) at which to render a frame (EGL).
    frame_size : (int, int)
        Width and height of the frames.
    camera : dict, optional
        ``TrunkSim.render`` keywords (``azimuth``, ``elevation``, ``distance``).
    **params
        Avoidance parameters (:data:`~gnnmpc_lite.avoidance.TRUNK_AVOIDANCE`).

    Returns
    -------
    ScenarioResult
    """
    from .references import circle, rest
    from .sim.judge import ContactJudge
    from .tracking import blas_threads, trunk_controller

    if not isinstance(scenario, Scenario):
        raise TypeError(f"`scenario` must be a Scenario, got {type(scenario).__name__}")
    obs = scenario.obstacles
    plant, (parked, parked_r) = PLANTS.get(len(obs))
    for j in range(len(obs)):
        plant.set_obstacle(j, parked[j], parked_r[j])  # the cached rest pose is the one without obstacles
    x = plant.reset()
    rest_pose = plant.rest_state()
    dt, T = plant.dt, int(round(scenario.seconds / plant.dt))
    if scenario.reference == "rest":
        ref = rest(rest_pose, seconds=scenario.seconds, dt=dt)
    else:
        ref = circle(0.04, 10.0, rest_pose=rest_pose, seconds=scenario.seconds, dt=dt)
        ref = ref.hold_start(int(round(scenario.settle / dt)))
    constraint_fn, cost_fn = obstacle_avoidance(obs, dt, method, **params)
    ctrl = trunk_controller(model, plant, ref, constraint_fn=constraint_fn, cost_fn=cost_fn)
    ctrl.set_reference(ref)
    judge = ContactJudge(plant)
    times = np.arange(T + 1) * dt
    centres = np.stack([ob.position(times) for ob in obs], axis=1) if obs else np.zeros((T + 1, 0, 3))
    frame_steps = {int(round(float(t) / dt)): float(t) for t in frames_at}
    xs = np.empty((T + 1,) + x.shape)
    frames = {}
    t0 = time.perf_counter()
    with blas_threads(1):
        for n in range(T + 1):
            for j, ob in enumerate(obs):
                plant.set_obstacle(j, centres[n, j], ob.radius)
            xs[n] = plant.true_state()
            judge.sample()
            if n in frame_steps:
                frames[frame_steps[n]] = plant.render(width=frame_size[0], height=frame_size[1], **(camera or {}))
            if n == T:
                break
            x = plant.step(ctrl.step(x))
    wall = time.perf_counter() - t0
    x_ref = ref.window(0, T + 1)
    return ScenarioResult(scenario, method, times, xs, x_ref, centres, judge.record(), ctrl.timings,
                          ctrl.failures, frames, wall)
