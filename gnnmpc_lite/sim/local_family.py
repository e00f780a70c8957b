r"""The *local* trunk family: a tendon-driven trunk of any ``M`` discs whose physics is local and O(M) to simulate.

Why a second family. In :mod:`gnnmpc_lite.sim.serial_family` every tendon is a position servo on its whole length and
the discs hang on a serial joint chain: a disc's acceleration depends on the shape of its entire segment
(Assumption 1 of Eberhard et al. fails) and MuJoCo's joint-space mass matrix is dense (~110 s per control step
at ``M = 1000``). This family is local by construction:

* **Free discs.** Disc ``k = 0..M-1`` rests at :math:`(0, 0, -(k+1)\ell)`, :math:`\ell = 0.32/30` m, on three
  slide joints of its own (the sheath below keeps it level: no tilt), so the mass matrix is diagonal and a
  disc's state is exactly the node state :math:`[p, v]` (nothing hidden).
* **Passive connections.** Adjacent discs (and the base and disc 0) are joined by spring-damper spatial tendons:
  a centre spring (axial stiffness) and four diagonals from each rim site to the next side's site of the
  neighbour (shear stiffness). No equality constraints, no contacts.
* **Elastic foundation.** Every disc is tethered to its rest position (the slide joints' springs and dampers):
  a trunk in a soft sheath or gel, weightless (gravity is off, as if neutrally buoyant). The foundation keeps
  the response local in *space*: a deflection decays over a few discs, so the end effector of a 1000-disc member
  moves like that of a 30-disc one, and no disc's state leaves the range a small member shows.
* **Tension drive.** Segment ``s = 1, 2, 3`` owns four tendons (``px, nx, py, ny``) from the base through the
  same-named rim site of discs ``0 .. e_s - 2`` to the *centre* of disc ``e_s - 1``,
  :math:`e_s = \lceil s M / 3 \rceil`, each pulled with force :math:`T_0 \pm u` (the XM540's current mode: the
  force along a frictionless tendon *is* the input). The last piece is slanted, so the tension difference of
  an antagonistic pair pulls the segment's end disc sideways; along the way a disc feels only the tensions times
  its adjacent path geometry. A tendon's tension is the same on every piece, so each piece has its own motor
  with that tension (a test checks the forces against one long tendon): O(1) per link, not O(length).
  ``nu = 6`` for every ``M`` (``u = (a_{1x}, a_{1y}, a_{2x}, a_{2y}, a_{3x}, a_{3y})`` in newtons, the same bounds
  for every member).

One MuJoCo step per control period. MuJoCo's forces are explicit in the positions and velocities of a step, so
with one 10 ms step per control period the *sampled* map is exactly local too: a disc's next state depends on its
own state, its neighbours' and the input, nothing two links away (a test checks it; with several substeps an
axial wave crosses several discs per period, and a one-hop GNN cannot represent that map). The discs are heavy
enough (0.5 kg) that 10 ms resolves every mode (the fastest, the axial zig-zag, at ~90 rad/s).

Rest. The centre springs' rest lengths include the compression that the pretension :math:`T_0` causes (the
diagonals carry no force at rest), so the straight, evenly spaced pose is an exact equilibrium at zero input (no
settling, whatever ``M``).

Node attributes (:func:`node_attributes`), the static facts a GNN cannot see in the states: which segments'
tendons pass through the disc, at which disc they end, whether the disc is joined to the base, whether it is
the tip. The GNN's node network also sees the state relative to the node's rest state (:func:`rest_states`),
because the foundation pulls towards it.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

__all__ = ["FAMILY_MODEL", "LocalTrunkParams", "N_ATTR", "N_ATTR_PHYS", "N_ATTR_V1", "PHYSICS_FIELDS",
           "family_model", "input_map", "is_family_model", "is_member", "local_trunk", "local_trunk_mjcf", "member_model",
           "node_attributes", "physics_attributes", "rest_states", "segment_ends"]

#: The shipped family model (trained on members with M <= 30; ``benchmarks/local_family_training.py``).
FAMILY_MODEL = Path(__file__).resolve().parents[2] / "data" / "local_trunk_gnn.npz"

SIDES = {"px": (1.0, 0.0), "nx": (-1.0, 0.0), "py": (0.0, 1.0), "ny": (0.0, -1.0)}
_RING = ["px", "py", "nx", "ny"]  # the rim sites in angular order
N_ATTR = 11  # pass_1..3, end_1..3, first, tip, pre_1..3
N_ATTR_V1 = 8  # the first table (pass, end, first, tip), still accepted for models trained on it
N_ATTR_PHYS = 18  # the table and the member's physics (physics_attributes; gnnmpc_lite.sim.local_physics)


@dataclass(frozen=True)
class LocalTrunkParams:
    """Every figure of a local-family member (SI units).

    Parameters
    ----------
    link_length : float
        Spacing :math:`\\ell` of the discs at rest (m).
    disc_radius, disc_mass : float
        Radial offset of the rim sites (m) and mass of a disc (kg).
    backbone_stiffness, backbone_damping : float
        The spring between adjacent disc centres (N/m, N s/m): axial stiffness.
    shear_stiffness, shear_damping : float
        Each of the four diagonal springs between adjacent discs (rim site to the next side's site of the
        neighbour; N/m, N s/m): shear stiffness.
    foundation_stiffness, foundation_damping : float
        Tether of a disc to its rest position, per axis (N/m, N s/m).
    pretension : float
        :math:`T_0`, every tendon's force at zero input (N).
    u_max : float
        Input bound (N): each input lies in ``[-u_max, u_max]``, ``u_max <= pretension`` so no tendon pushes.
    timestep : float
        MuJoCo step (s).
    tip_mass_factor : float
        Mass (and inertia) of the last disc, the tip, in units of ``disc_mass`` (> 0; 1, the default, is the
        uniform trunk; a payload at the tip is ``> 1``). Every other disc weighs ``disc_mass``.
    control_substeps : int
        MuJoCo steps per control step (control period ``dt = timestep * control_substeps``; 1 keeps the
        sampled map one-hop local, module docstring).
    """

    link_length: float = 0.32 / 30
    disc_radius: float = 0.008
    disc_mass: float = 0.5
    backbone_stiffness: float = 1000.0
    backbone_damping: float = 10.0
    shear_stiffness: float = 50.0
    shear_damping: float = 1.0
    foundation_stiffness: float = 5.0
    foundation_damping: float = 2.5
    pretension: float = 0.1
    u_max: float = 0.1
    timestep: float = 0.01
    control_substeps: int = 1
    tip_mass_factor: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "control_substeps":  # numpy integers are the integers they are
                if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1:
                    raise ValueError(f"`control_substeps` must be an int >= 1, got {v!r}")
                object.__setattr__(self, f.name, int(v))
            elif isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) or v < 0:
                raise ValueError(f"`{f.name}` must be a finite number >= 0, got {v!r}")
            else:
                object.__setattr__(self, f.name, float(v))
        for name in ("link_length", "disc_radius", "disc_mass", "backbone_stiffness", "timestep", "tip_mass_factor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"`{name}` must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.u_max <= self.pretension:
            raise ValueError(f"need 0 < u_max <= pretension, got u_max={self.u_max}, pretension={self.pretension}")


def _check_m(n_node) -> int:
    if isinstance(n_node, bool) or not isinstance(n_node, (int, np.integer)) or n_node < 1:
        raise ValueError(f"`n_node` must be an int >= 1, got {n_node!r}")
    return int(n_node)


def segment_ends(n_node: int) -> tuple:
    """Disc counts :math:`e_s = \\lceil s M / 3 \\rceil`, ``s = 1, 2, 3``: segment ``s`` ends at disc ``e_s - 1``."""
    m = _check_m(n_node)
    return tuple(math.ceil(s * m / 3) for s in (1, 2, 3))


def node_attributes(n_node: int, width: int = N_ATTR, params: LocalTrunkParams | None = None) -> np.ndarray:
    """Static node attributes ``(M, width)`` of the member: ``[pass_1..3, end_1..3, first, tip, pre_1..3]`` (0 or 1).

    ``pass_s``: segment ``s``'s tendons pass through (or end at) the disc; ``end_s``: they end at it;
    ``first``: the disc is joined to the base; ``tip``: it is the last disc; ``pre_s``: segment ``s``'s slanted end
    pieces start at the disc (it is the one above the end disc, so it feels the end pieces' reaction, the input
    that pulls the end disc sideways, and a different link below it than above).

    Without ``pre_s`` the one-hop map is not a function of what a homogeneous GNN sees: the disc above an end disc
    looks like any other passed disc, yet the input acts on it (measured: a linear per-node fit of the one-step
    map reaches 1 - R^2 ~ 1e-3 on the lateral increments, a linear fit with the GNN's inputs 0.4 without ``pre_s``
    and 0.01 with them).

    Parameters
    ----------
    n_node : int
        ``M >= 1``.
    width : int
        ``N_ATTR`` (11, default), ``N_ATTR_V1`` (8: the first table, without ``pre_s``, for models trained on it)
        or ``N_ATTR_PHYS`` (18: the table, then the member's physics, :func:`physics_attributes`).
    params : LocalTrunkParams, optional
        The member's physics (default nominal); used only by ``N_ATTR_PHYS``.
    """
    m = _check_m(n_node)
    if width not in (N_ATTR, N_ATTR_V1, N_ATTR_PHYS):
        raise ValueError(f"`width` must be {N_ATTR}, {N_ATTR_V1} or {N_ATTR_PHYS}, got {width!r}")
    if width == N_ATTR_PHYS:
        return np.hstack([node_attributes(m), physics_attributes(m, params)])
    a = np.zeros((m, N_ATTR))
    k = np.arange(m)
    for s, e in enumerate(segment_ends(m)):
        a[:, s] = k < e
        a[e - 1, 3 + s] = 1.0
        if e >= 2:  # the end pieces start at disc e - 2 (at the base when the segment ends at disc 0)
            a[e - 2, 8 + s] = 1.0
    a[0, 6] = 1.0
    a[-1, 7] = 1.0
    return a[:, :width]


#: The parameters a physics attribute holds, in column order (``disc_mass``: the node's own mass, the tip's
#: ``tip_mass_factor`` included).
PHYSICS_FIELDS = ("disc_mass", "backbone_stiffness", "shear_stiffness", "foundation_stiffness", "backbone_damping",
                  "shear_damping", "foundation_damping")


def physics_attributes(n_node: int, params: LocalTrunkParams | None = None) -> np.ndarray:
    r"""The member's physics per node ``(M, 7)``: :math:`\log(\theta / \theta^\mathrm{nominal})` of each of
    :data:`PHYSICS_FIELDS` (zero on the nominal member; the ``disc_mass`` column of the tip holds its own mass).

    Parameters
    ----------
    n_node : int
        ``M >= 1``.
    params : LocalTrunkParams, optional
        Default nominal (all zeros).
    """
    m = _check_m(n_node)
    p = LocalTrunkParams() if params is None else params
    if not isinstance(p, LocalTrunkParams):
        raise TypeError(f"`params` must be a LocalTrunkParams, got {type(p).__name__}")
    nominal = LocalTrunkParams()
    out = np.zeros((m, len(PHYSICS_FIELDS)))
    for c, name in enumerate(PHYSICS_FIELDS):
        value = getattr(p, name)
        if not value > 0:
            raise ValueError(f"a physics attribute needs `{name}` > 0, got {value!r}")
        out[:, c] = math.log(value / getattr(nominal, name))
    out[-1, 0] = math.log(p.disc_mass * p.tip_mass_factor / nominal.disc_mass)
    return out


def rest_states(n_node: int, params: LocalTrunkParams | None = None) -> np.ndarray:
    """The straight rest pose ``(M, 6)``: disc ``k`` at :math:`(0, 0, -(k+1)\\ell)`, at rest."""
    m = _check_m(n_node)
    p = LocalTrunkParams() if params is None else params
    x = np.zeros((m, 6))
    x[:, 2] = -p.link_length * np.arange(1, m + 1)
    return x


def _pieces(n_node: int) -> list:
    """Tendon pieces ``(k, side, kind, segments)``: on link ``k`` (disc ``k-1``, or the base, to disc ``k``), the
    ``"through"`` piece (rim site to rim site) carries the segments that go on, the ``"end"`` piece (rim site to
    disc ``k``'s centre) those ending at disc ``k``."""
    ends, out = segment_ends(n_node), []
    for k in range(n_node):
        through = [s for s, e in enumerate(ends) if e - 1 > k]
        end = [s for s, e in enumerate(ends) if e - 1 == k]
        for side in SIDES:
            if through:
                out.append((k, side, "through", through))
            if end:
                out.append((k, side, "end", end))
    return out


def local_trunk_mjcf(n_node: int, params: LocalTrunkParams | None = None) -> str:
    """MJCF text of the ``n_node``-disc member (module docstring); bodies ``disc_0 .. disc_{M-1}``, a flat tree."""
    m = _check_m(n_node)
    p = LocalTrunkParams() if params is None else params
    if not isinstance(p, LocalTrunkParams):
        raise TypeError(f"`params` must be a LocalTrunkParams, got {type(p).__name__}")
    ell, r = p.link_length, p.disc_radius
    out = ['<mujoco model="local_trunk_%d">' % m,
           f'  <option timestep="{p.timestep!r}" gravity="0 0 0" integrator="implicitfast">',
           '    <flag contact="disable"/>', '  </option>',
           f'  <size memory="{max(8, m // 10)}M"/>',
           '  <default><site size="0.002" rgba="0.2 0.2 0.8 1"/></default>',
           '  <worldbody>', '    <body name="base">']
    for side, (cx, cy) in SIDES.items():
        out.append(f'      <site name="base_{side}" pos="{cx * r!r} {cy * r!r} 0"/>')
    out.append('      <site name="base_c" pos="0 0 0"/>')
    out.append('    </body>')
    for k in range(m):
        mass = p.disc_mass * p.tip_mass_factor if k == m - 1 else p.disc_mass  # x * 1.0 == x: the default is uniform
        inertia = mass * r * r / 4
        out.append(f'    <body name="disc_{k}" pos="0 0 {-(k + 1) * ell!r}">')
        out.append(f'      <inertial pos="0 0 0" mass="{mass!r}" diaginertia="{inertia!r} {inertia!r} '
                   f'{2 * inertia!r}"/>')
        for ax, axis in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1")):
            out.append(f'      <joint name="d{k}_{ax}" type="slide" axis="{axis}" stiffness="{p.foundation_stiffness!r}" '
                       f'damping="{p.foundation_damping!r}"/>')
        out.append(f'      <geom type="cylinder" size="{r!r} 0.001" contype="0" conaffinity="0" rgba="0.7 0.7 0.7 1"/>')
        for side, (cx, cy) in SIDES.items():
            out.append(f'      <site name="d{k}_{side}" pos="{cx * r!r} {cy * r!r} 0"/>')
        out.append(f'      <site name="d{k}_c" pos="0 0 0"/>')
        out.append('    </body>')
    out.append('  </worldbody>')
    diag = math.sqrt(ell * ell + 2 * r * r)  # rim site to the next side's rim site, at rest
    slant = math.sqrt(ell * ell + r * r)  # rim site to the next disc's centre (an end piece), at rest
    pieces = _pieces(m)
    axial_pull = [0.0] * m  # tendon force along link k at rest (the centre spring carries it as compression)
    for k, _, kind, segs in pieces:
        axial_pull[k] += len(segs) * p.pretension * (1.0 if kind == "through" else ell / slant)
    out.append('  <tendon>')
    for k in range(m):  # link k joins disc k-1 (the base for k = 0) and disc k
        upper = "base" if k == 0 else f"d{k - 1}"
        rest = ell + axial_pull[k] / p.backbone_stiffness  # compressed to ell by the pretension
        out.append(f'    <spatial name="spine_{k}" stiffness="{p.backbone_stiffness!r}" damping="{p.backbone_damping!r}" '
                   f'springlength="{rest!r}"><site site="{upper}_c"/><site site="d{k}_c"/></spatial>')
        for a, b in zip(_RING, _RING[1:] + _RING[:1]):  # diagonals: shear stiffness, no force at rest
            out.append(f'    <spatial name="shear_{k}_{a}" stiffness="{p.shear_stiffness!r}" '
                       f'damping="{p.shear_damping!r}" springlength="{diag!r}"><site site="{upper}_{a}"/>'
                       f'<site site="d{k}_{b}"/></spatial>')
    for k, side, kind, _ in pieces:
        upper = "base" if k == 0 else f"d{k - 1}"
        lower = f"d{k}_{side}" if kind == "through" else f"d{k}_c"
        out.append(f'    <spatial name="{kind}_{k}_{side}"><site site="{upper}_{side}"/><site site="{lower}"/></spatial>')
    out.append('  </tendon>')
    out.append('  <actuator>')
    for k, side, kind, segs in pieces:  # force -(n T0 + ctrl), ctrl = the carried segments' +-u (input_map)
        n = len(segs)
        out.append(f'    <general name="pull_{kind}_{k}_{side}" tendon="{kind}_{k}_{side}" gainprm="-1" '
                   f'biastype="affine" biasprm="{-n * p.pretension!r} 0 0" forcelimited="true" '
                   f'forcerange="{-n * (p.pretension + p.u_max)!r} 0"/>')
    out.append('  </actuator>')
    out.append('</mujoco>')
    return "\n".join(out)


INPUT_BLOCK = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))  # px, nx, py, ny <- (a_x, a_y)


def input_map(n_node: int) -> np.ndarray:
    """``ctrl = input_map @ u``, shape ``(n_pieces, 6)``: each tendon piece's motor gets the sum of the signed
    inputs of the segments it carries (module docstring: one motor per piece, all with the tendon's tension)."""
    pieces = _pieces(_check_m(n_node))
    block = dict(zip(SIDES, np.array(INPUT_BLOCK)))
    S = np.zeros((len(pieces), 6))
    for row, (_, side, _, segs) in enumerate(pieces):
        for s in segs:
            S[row, 2 * s:2 * s + 2] = block[side]
    return S


def local_trunk(n_node: int, params: LocalTrunkParams | None = None, **plant_kwargs):
    r"""The ``n_node``-disc member as a :class:`~gnnmpc_lite.sim.plant.MujocoPlant` (every disc a node, ``chain(M)``).

    Parameters
    ----------
    n_node : int
        ``M >= 1`` discs.
    params : LocalTrunkParams, optional
    **plant_kwargs
        Passed to ``MujocoPlant`` (``noise_std``, ``delay_steps``, ``seed``, ``strict``, ...).

    Returns
    -------
    MujocoPlant
        ``nu = 6`` (newtons of antagonistic tension, :math:`|u| \le` ``u_max``), ``dt = 0.01`` s, states (M, 6).
        Its ``node_attributes`` and ``rest_states`` are set on it.
    """
    from ..gnn.graph import chain
    from .plant import MujocoPlant

    m = _check_m(n_node)
    p = LocalTrunkParams() if params is None else params
    model = local_trunk_mjcf(m, p)
    plant = MujocoPlant(model, [f"disc_{k}" for k in range(m)], input_map(m), -p.u_max, p.u_max,
                        dt=p.timestep * p.control_substeps, base="base", graph=chain(m), rest_time=0.0, **plant_kwargs)
    plant.node_attributes = node_attributes(m)
    plant.rest_states = rest_states(m, p)
    plant.family, plant.family_params = "local_trunk", p
    return plant


def is_member(plant) -> bool:
    """Whether ``plant`` is a member of this family (built by :func:`local_trunk`, e.g. from a plant file of the
    ``local_trunk`` generator): its ``family`` is ``"local_trunk"`` and it carries the family's node attributes."""
    attrs = getattr(plant, "node_attributes", None)
    return (getattr(plant, "family", None) == "local_trunk" and attrs is not None
            and np.array_equal(attrs, node_attributes(int(plant.n_node))))


def is_family_model(model) -> bool:
    """Whether ``model`` is a family GNN that :func:`member_model` can move onto any member: a GNN on a chain whose
    node attributes are this family's table (:func:`node_attributes`, 11 or 8 columns) of its own size."""
    cfg, graph, attrs = getattr(model, "config", None), getattr(model, "graph", None), getattr(model, "node_attr", None)
    if cfg is None or graph is None or attrs is None or cfg.attr_dim not in (N_ATTR, N_ATTR_V1, N_ATTR_PHYS):
        return False
    m = int(graph.n_node)
    if np.shape(attrs) != (m, cfg.attr_dim):
        return False
    if cfg.attr_dim == N_ATTR_PHYS:  # the table, then any member's physics
        return bool(np.array_equal(attrs[:, :N_ATTR], node_attributes(m)) and np.all(np.isfinite(attrs)))
    return np.array_equal(attrs, node_attributes(m, cfg.attr_dim))


def member_model(model, n_node: int, params: LocalTrunkParams | None = None):
    """A family GNN moved onto the ``n_node``-disc member: its chain, node attributes and rest states (those the
    model's ``GNNConfig`` uses), the same weights (:meth:`~gnnmpc_lite.gnn.GNNDynamics.on_graph`). ``params``: the
    member's physics (default nominal), which a model with ``N_ATTR_PHYS`` attributes sees; the others ignore it."""
    from ..gnn.graph import chain

    m = _check_m(n_node)
    if params is not None and not isinstance(params, LocalTrunkParams):
        raise TypeError(f"`params` must be a LocalTrunkParams, got {type(params).__name__}")
    cfg = model.config
    return model.on_graph(chain(m), node_attributes(m, cfg.attr_dim, params) if cfg.attr_dim else None,
                          rest_states(m, params) if cfg.rest_offset else None)


def family_model(n_node: int, path=None, params: LocalTrunkParams | None = None):
    """The shipped family model (or the one at ``path``) on the ``n_node``-disc member (:func:`member_model`)."""
    from ..io import load_model

    return member_model(load_model(FAMILY_MODEL if path is None else path), n_node, params)
