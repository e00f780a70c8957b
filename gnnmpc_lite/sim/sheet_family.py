r"""The sheet family: a horizontal sheet of ``nx`` x ``ny`` discs on a 2-D grid, local by construction, O(M) per step.

The second high-dimensional system of the library, on a graph that is not a chain (every interior node has four
neighbours). Like the local trunk family (:mod:`gnnmpc_lite.sim.local_family`) it is built so that Assumption 1 of
Eberhard et al. holds exactly and MuJoCo's cost per step is linear in ``M = nx ny``:

* **Free discs.** Disc ``(i, j)`` (column ``i``, row ``j``) rests at :math:`(i\ell, j\ell, 0)` on three slide joints
  of its own: the mass matrix is diagonal and the disc's state is exactly the node state :math:`[p, v]`.
* **Isotropic links.** Each pair of grid neighbours is joined by a *zero-rest-length* spring (a spatial tendon of
  stiffness :math:`k` and spring length 0): its force :math:`-k (p^i - p^j)` is linear and the same in every
  direction, so a link along ``x`` and a link along ``y`` act alike on the same relative displacement (a GNN's
  edge network sees only :math:`x^i - x^j`, not the edge's direction). At rest every link carries the tension
  :math:`k\ell` (a pretensioned net).
* **Elastic foundation, which also holds the edge.** Every disc is tethered to its rest position by its joints'
  springs and dampers (:math:`k_f`, :math:`c_f`). An edge disc lacks a neighbour on one side, so its tether's
  anchor lies outward by :math:`k\ell / k_f` (the joint's ``springref``): the tether carries the pretension of
  the missing link and the grid is an exact equilibrium at zero input. The stiffness of the tether is the same for
  every disc, so every node obeys the same law,

  .. math::

      m \dot v^i = -k \sum_{j \in \mathcal N(i)} (\tilde p^i - \tilde p^j) - k_f \tilde p^i - c_f v^i + f^i(u),

  with :math:`\tilde p = p - \bar p` the offset from rest and :math:`\mathcal N(i)` the grid neighbours (two,
  three or four): the edge is the graph's, nothing a node attribute must say.
* **Tension drive.** The four neighbours of the centre disc :math:`c = (\lfloor n_x/2 \rfloor, \lfloor n_y/2
  \rfloor)` are each pulled by an antagonistic pair of cables to pulleys far away (:math:`D` along the row or
  column, contacts off: the cables run just above the sheet), with forces :math:`T_0 \pm u_k`:
  ``u = (u_E, u_W, u_N, u_S)`` (newtons), the east and west discs pulled along ``x``, the north and south discs
  along ``y`` (net force :math:`2 u_k`). ``nu = 4`` for every size; a cable acts on its disc only.
* **The tracked node** is the centre disc, moved through the links by the pulls on its neighbours. It is the last
  node (``M - 1``, the library's end-effector convention): nodes are the cells in row-major order with the centre
  moved to the end (:func:`node_order`). A ``base`` site 0.1 m above the centre gives the references their plane
  (the base frame's ``xy`` plane is the sheet's).

One MuJoCo step (the ``Euler`` integrator, implicit in the joint dampers only, which are per disc) per 10 ms
control period: the sampled map is exactly one-hop local (a test checks it). The fastest mode,
:math:`\sqrt{(8k + k_f)/m} \approx 28` rad/s, is well resolved; every mode decays at :math:`c_f / 2m` per second
(the rest spectral radius of the sampled map is :math:`e^{-c_f h / 2m}`-ish, 0.985). A deflection decays over
:math:`\sqrt{k/k_f} \approx 3` spacings, so the centre of a 32 x 32 sheet moves like that of a 15 x 15 one.

Node attributes (:func:`node_attributes`): which of the four pulls acts on the disc (one-hot, four columns; zero
elsewhere). Gravity is off (the sheet floats, as on an air table).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

__all__ = ["MAX_SIDE", "MIN_SIDE", "N_ATTR", "PULLS", "SHEET_MODEL", "SheetParams", "actuated_cells", "centre",
           "family_dims", "input_map", "is_sheet_member", "is_sheet_model", "node_attributes", "node_order",
           "rest_states", "sheet", "sheet_mjcf", "sheet_model", "sheet_reach"]

#: The shipped sheet model (trained on sheets of at most 100 nodes; ``benchmarks/sheet_training.py``).
SHEET_MODEL = Path(__file__).resolve().parents[2] / "data" / "sheet_gnn.npz"
MIN_SIDE, MAX_SIDE = 3, 32
#: The pulled neighbours of the centre: name, cell offset, pulled axis (0: x, 1: y); input ``k`` is ``PULLS[k]``.
PULLS = (("E", (1, 0), 0), ("W", (-1, 0), 0), ("N", (0, 1), 1), ("S", (0, -1), 1))
N_ATTR = len(PULLS)


@dataclass(frozen=True)
class SheetParams:
    """Every figure of a sheet (SI units).

    Parameters
    ----------
    spacing : float
        Grid spacing :math:`\\ell` at rest (m).
    disc_mass : float
        Mass of a disc (kg).
    link_stiffness : float
        :math:`k` of each zero-length link spring (N/m).
    foundation_stiffness, foundation_damping : float
        :math:`k_f`, :math:`c_f`: every disc's tether to its rest position, per axis (N/m, N s/m).
    pretension : float
        :math:`T_0`, every cable's force at zero input (N).
    u_max : float
        Input bound (N), ``0 < u_max <= pretension`` (no cable pushes).
    anchor_distance : float
        :math:`D`, distance from a pulled disc to its cables' pulleys (m).
    timestep : float
        MuJoCo step = control period (s).
    """

    spacing: float = 0.02
    disc_mass: float = 0.5
    link_stiffness: float = 50.0
    foundation_stiffness: float = 5.0
    foundation_damping: float = 1.5
    pretension: float = 0.1
    u_max: float = 0.1
    anchor_distance: float = 1.0
    timestep: float = 0.01

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v < 0:
                raise ValueError(f"`{f.name}` must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        for name in ("spacing", "disc_mass", "link_stiffness", "foundation_stiffness", "anchor_distance", "timestep"):
            if not getattr(self, name) > 0:
                raise ValueError(f"`{name}` must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.u_max <= self.pretension:
            raise ValueError(f"need 0 < u_max <= pretension, got u_max={self.u_max}, pretension={self.pretension}")


def _sides(nx, ny) -> tuple:
    for name, v in (("nx", nx), ("ny", ny)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not MIN_SIDE <= v <= MAX_SIDE:
            raise ValueError(f"`{name}` must be an int in [{MIN_SIDE}, {MAX_SIDE}], got {v!r}")
    return int(nx), int(ny)


def _params(params) -> SheetParams:
    p = SheetParams() if params is None else params
    if not isinstance(p, SheetParams):
        raise TypeError(f"`params` must be a SheetParams, got {type(p).__name__}")
    return p


def centre(nx: int, ny: int) -> tuple:
    """The centre cell ``(nx // 2, ny // 2)``: the tracked disc."""
    nx, ny = _sides(nx, ny)
    return nx // 2, ny // 2


def actuated_cells(nx: int, ny: int) -> list:
    """The cells ``(i, j)`` of the pulled discs, in input order (:data:`PULLS`: east, west, north, south)."""
    ci, cj = centre(nx, ny)
    return [(ci + di, cj + dj) for _, (di, dj), _ in PULLS]


def node_order(nx: int, ny: int) -> np.ndarray:
    """``order (M,)``: node ``n`` is the row-major cell ``order[n] = j nx + i``; every cell in row-major order
    except the centre, which is the last node (the tracked end effector)."""
    ci, cj = centre(nx, ny)
    c = cj * nx + ci
    cells = np.arange(nx * ny)
    return np.concatenate([cells[cells != c], [c]])


def node_attributes(nx: int, ny: int) -> np.ndarray:
    """Static node attributes ``(M, 4)``: column ``k`` is 1 on the disc that input ``k`` pulls (:data:`PULLS`)."""
    nx, ny = _sides(nx, ny)
    node = np.empty(nx * ny, dtype=np.int64)
    node[node_order(nx, ny)] = np.arange(nx * ny)
    a = np.zeros((nx * ny, N_ATTR))
    for k, (i, j) in enumerate(actuated_cells(nx, ny)):
        a[node[j * nx + i], k] = 1.0
    return a


def rest_states(nx: int, ny: int, params: SheetParams | None = None) -> np.ndarray:
    """The flat rest grid ``(M, 6)`` in node order: cell ``(i, j)`` at :math:`(i\\ell, j\\ell, 0)`, at rest."""
    nx, ny = _sides(nx, ny)
    p = _params(params)
    order = node_order(nx, ny)
    x = np.zeros((nx * ny, 6))
    x[:, 0] = p.spacing * (order % nx)
    x[:, 1] = p.spacing * (order // nx)
    return x


def _name(i, j) -> str:
    return f"d_{i}_{j}"


def sheet_mjcf(nx: int, ny: int, params: SheetParams | None = None) -> str:
    """MJCF text of the ``nx`` x ``ny`` sheet (module docstring); bodies ``d_i_j``, a flat tree."""
    nx, ny = _sides(nx, ny)
    p = _params(params)
    ell, kf = p.spacing, p.foundation_stiffness
    ci, cj = centre(nx, ny)
    shift = p.link_stiffness * ell / kf  # an edge tether's anchor offset: it carries the missing link's tension
    out = [f'<mujoco model="sheet_{nx}x{ny}">',
           f'  <option timestep="{p.timestep!r}" gravity="0 0 0" integrator="Euler">',
           '    <flag contact="disable"/>', '  </option>',
           f'  <size memory="{max(8, nx * ny // 40)}M"/>',
           '  <worldbody>',
           f'    <body name="base" pos="{ci * ell!r} {cj * ell!r} 0.1"><site name="base_c"/></body>']
    pulled = {cell: k for k, cell in enumerate(actuated_cells(nx, ny))}
    for k, (i, j) in enumerate(actuated_cells(nx, ny)):
        axis = PULLS[k][2]
        for sign, tag in ((1.0, "p"), (-1.0, "n")):
            pos = [i * ell, j * ell, 0.0]
            pos[axis] += sign * p.anchor_distance
            out.append(f'    <site name="pulley_{k}_{tag}" pos="{pos[0]!r} {pos[1]!r} 0"/>')
    inertia = 1e-4 * p.disc_mass
    for j in range(ny):
        for i in range(nx):
            out.append(f'    <body name="{_name(i, j)}" pos="{i * ell!r} {j * ell!r} 0">')
            out.append(f'      <inertial pos="0 0 0" mass="{p.disc_mass!r}" diaginertia="{inertia!r} {inertia!r} '
                       f'{inertia!r}"/>')
            ref = ((i == nx - 1) - (i == 0), (j == ny - 1) - (j == 0), 0)
            for ax, axis, r in (("x", "1 0 0", ref[0]), ("y", "0 1 0", ref[1]), ("z", "0 0 1", 0)):
                out.append(f'      <joint name="{_name(i, j)}_{ax}" type="slide" axis="{axis}" stiffness="{kf!r}" '
                           f'damping="{p.foundation_damping!r}" springref="{r * shift!r}"/>')
            out.append(f'      <site name="{_name(i, j)}_c"/>')
            if (i, j) in pulled:
                out.append(f'      <geom type="sphere" size="{0.3 * ell!r}" rgba="0.8 0.3 0.2 1"/>')
            else:
                out.append(f'      <geom type="cylinder" size="{0.3 * ell!r} 0.001" rgba="0.7 0.7 0.7 1"/>')
            out.append('    </body>')
    out.append('  </worldbody>')
    out.append('  <tendon>')
    links = [((i, j), (i + 1, j)) for j in range(ny) for i in range(nx - 1)]
    links += [((i, j), (i, j + 1)) for j in range(ny - 1) for i in range(nx)]
    for a, b in links:
        out.append(f'    <spatial name="link_{_name(*a)}_{_name(*b)}" stiffness="{p.link_stiffness!r}" '
                   f'springlength="0"><site site="{_name(*a)}_c"/><site site="{_name(*b)}_c"/></spatial>')
    for k, (i, j) in enumerate(actuated_cells(nx, ny)):
        for tag in ("p", "n"):
            out.append(f'    <spatial name="cable_{k}_{tag}"><site site="{_name(i, j)}_c"/>'
                       f'<site site="pulley_{k}_{tag}"/></spatial>')
    out.append('  </tendon>')
    out.append('  <actuator>')  # force -(T0 + ctrl) on the cable (it shortens it), ctrl = +-u_k (input_map)
    for k in range(N_ATTR):
        for tag in ("p", "n"):
            out.append(f'    <general name="pull_{k}_{tag}" tendon="cable_{k}_{tag}" gainprm="-1" biastype="affine" '
                       f'biasprm="{-p.pretension!r} 0 0" forcelimited="true" '
                       f'forcerange="{-(p.pretension + p.u_max)!r} 0"/>')
    out.append('  </actuator>')
    out.append('</mujoco>')
    return "\n".join(out)


def input_map(n_input: int = N_ATTR) -> np.ndarray:
    """``ctrl = input_map @ u``, shape ``(8, 4)``: input ``k`` adds to the tension of its pair's cable towards the
    positive axis and takes as much from the other (net force :math:`2 u_k` along ``+x`` or ``+y``)."""
    S = np.zeros((2 * n_input, n_input))
    for k in range(n_input):
        S[2 * k, k], S[2 * k + 1, k] = 1.0, -1.0
    return S


def sheet(nx: int, ny: int | None = None, params: SheetParams | None = None, **plant_kwargs):
    r"""The ``nx`` x ``ny`` sheet as a :class:`~gnnmpc_lite.sim.plant.MujocoPlant` (every disc a node, the grid).

    Parameters
    ----------
    nx, ny : int
        Columns and rows in ``[3, 32]`` (``ny`` default ``nx``).
    params : SheetParams, optional
    **plant_kwargs
        Passed to ``MujocoPlant`` (``noise_std``, ``delay_steps``, ``seed``, ``reset_perturbation``, ...).

    Returns
    -------
    MujocoPlant
        ``nu = 4`` (newtons, :math:`|u_k| \le` ``u_max``), ``dt = 0.01`` s, states ``(M, 6)`` in node order
        (:func:`node_order`; node ``M - 1`` is the centre), graph :func:`~gnnmpc_lite.gnn.graph.grid`. Its
        ``node_attributes``, ``rest_states``, ``family = "sheet"``, ``family_params`` and ``sheet_shape`` are set.
    """
    from ..gnn.graph import grid
    from .plant import MujocoPlant

    nx, ny = _sides(nx, nx if ny is None else ny)
    p = _params(params)
    order = node_order(nx, ny)
    names = [_name(c % nx, c // nx) for c in order]
    plant = MujocoPlant(sheet_mjcf(nx, ny, p), names, input_map(), -p.u_max, p.u_max, dt=p.timestep, base="base",
                        graph=grid(nx, ny, order), rest_time=0.0, **plant_kwargs)
    plant.node_attributes = node_attributes(nx, ny)
    plant.rest_states = rest_states(nx, ny, p)
    plant.family, plant.family_params, plant.sheet_shape = "sheet", p, (nx, ny)
    return plant


def is_sheet_member(plant) -> bool:
    """Whether ``plant`` was built by :func:`sheet` (its ``family`` is ``"sheet"`` and it has its node attributes)."""
    shape = getattr(plant, "sheet_shape", None)
    attrs = getattr(plant, "node_attributes", None)
    return (getattr(plant, "family", None) == "sheet" and shape is not None and attrs is not None
            and np.array_equal(attrs, node_attributes(*shape)))


def family_dims(model):
    """``(nx, ny)`` of the sheet whose grid, node attributes and rest states ``model`` carries, or ``None`` when it
    is not a sheet model (every factorisation ``nx ny = M`` with sides in ``[3, 32]`` is tried)."""
    from ..gnn.graph import grid

    cfg, graph, attrs = getattr(model, "config", None), getattr(model, "graph", None), getattr(model, "node_attr", None)
    if cfg is None or graph is None or attrs is None or cfg.attr_dim != N_ATTR or not cfg.rest_offset:
        return None
    m = int(graph.n_node)
    for nx in range(MIN_SIDE, MAX_SIDE + 1):
        ny = m // nx
        if nx * ny != m or not MIN_SIDE <= ny <= MAX_SIDE or not np.array_equal(attrs, node_attributes(nx, ny)):
            continue
        g = grid(nx, ny, node_order(nx, ny))
        if np.array_equal(g.senders, graph.senders) and np.array_equal(g.receivers, graph.receivers):
            return nx, ny
    return None


def is_sheet_model(model) -> bool:
    """Whether ``model`` is a sheet GNN that :func:`sheet_model` can move onto any sheet (:func:`family_dims`)."""
    return family_dims(model) is not None


def sheet_model(model, nx: int, ny: int | None = None, params: SheetParams | None = None):
    """A sheet GNN moved onto the ``nx`` x ``ny`` sheet: its grid, node attributes and rest states, the same weights
    (:meth:`~gnnmpc_lite.gnn.GNNDynamics.on_graph`); ``model`` ``None`` loads :data:`SHEET_MODEL`."""
    from ..gnn.graph import grid

    if model is None:
        from ..io import load_model

        model = load_model(SHEET_MODEL)
    nx, ny = _sides(nx, nx if ny is None else ny)
    if model.config.attr_dim != N_ATTR or not model.config.rest_offset:
        raise ValueError(f"a sheet model needs attr_dim={N_ATTR} and rest_offset=True, got attr_dim="
                         f"{model.config.attr_dim}, rest_offset={model.config.rest_offset}")
    return model.on_graph(grid(nx, ny, node_order(nx, ny)), node_attributes(nx, ny), rest_states(nx, ny, params))


#: Largest side on which :func:`sheet_reach` simulates (a deflection decays over ~3 spacings: a larger sheet's
#: centre moves as far).
REACH_SIDE = 15


def sheet_reach(nx: int, ny: int | None = None, params: SheetParams | None = None, seconds: float = 1.0) -> float:
    """Horizontal displacement (m) of the centre disc when the east and west pulls hold ``+u_max`` (both along
    ``+x``) for ``seconds`` from rest, simulated on the sheet with each side capped at :data:`REACH_SIDE`."""
    nx, ny = _sides(nx, nx if ny is None else ny)
    p = _params(params)
    plant = sheet(min(nx, REACH_SIDE), min(ny, REACH_SIDE), p)
    x0 = x = plant.reset()
    u = np.array([p.u_max, p.u_max, 0.0, 0.0])
    for _ in range(int(round(seconds / plant.dt))):
        x = plant.step(u)
    return float(np.linalg.norm(x[-1, :2] - x0[-1, :2]))
