"""Property tests on the file and wire boundaries (hypothesis, bounded, deterministic).

* Every single-bit flip and every truncation of a shipped model or dataset file either loads to exactly the same
  contents or raises ``ValueError`` naming the file (never another exception, never different values).
  Oracle: the unmodified file, loaded once. Bit positions are drawn half uniformly over the file and half from
  the zip structure (local headers, ``.npy`` headers, the central directory). A flip in a ``.npy`` header's
  length or shape used to load shifted or truncated arrays: numpy stops reading before the member's CRC-32 is
  checked, so the loader now checks every CRC itself.
* Random bytes offered as a status packet never yield a value from the bus, and a valid reply with one byte
  changed, dropped or inserted never yields a wrong one. Oracle: the servo memory the reply was built from.
"""

import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from gnnmpc_lite.data import load_dataset
from gnnmpc_lite.hardware import protocol as P
from gnnmpc_lite.hardware.bus import DynamixelBus
from gnnmpc_lite.hardware.fake import FakeSerialPort
from gnnmpc_lite.io import load_model

DATA = Path(__file__).resolve().parents[1] / "data"
MODEL, DATASET = DATA / "trunk_gnn.npz", DATA / "trunk_eval.npz"
pytestmark = pytest.mark.skipif(not (MODEL.is_file() and DATASET.is_file()),
                                reason=f"the shipped files {MODEL.name}, {DATASET.name} are missing")

FILES = {"model": (MODEL, load_model), "dataset": (DATASET, load_dataset)}


def bounded(n):
    """Deterministic, no deadline, ``n`` examples (the tmp_path/originals fixtures are safe to reuse across them)."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def model_contents(m):
    """Everything a model file stores, as plain values/arrays."""
    out = {"config": m.config, "dt": m.dt, "nu": m.nu, "n_node": m.graph.n_node,
           "senders": m.graph.senders, "receivers": m.graph.receivers}
    for name in type(m.norm).FIELDS:
        out[f"norm_{name}"] = getattr(m.norm, name)
    for net_name, net in (("psi", m.psi), ("phi", m.phi)):
        for i, (w, b) in enumerate(zip(net.weights, net.biases)):
            out[f"{net_name}_W{i}"], out[f"{net_name}_b{i}"] = w, b
    return out


def dataset_contents(d):
    return {"x": d.x, "u": d.u, "seeds": d.seeds, "dt": d.dt, "meta": d.meta}


CONTENTS = {"model": model_contents, "dataset": dataset_contents}


def assert_same(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k  # bit for bit (no NaN in them)
        else:
            assert a[k] == b[k], k


@pytest.fixture(scope="module")
def originals():
    out = {}
    for kind, (path, load) in FILES.items():
        data = path.read_bytes()
        structure = sorted(m.start() for m in re.finditer(b"PK|\x93NUMPY", data))  # zip and .npy headers
        out[kind] = (data, structure, CONTENTS[kind](load(path)))
    return out


def load_or_refuse(kind, path, original):
    """The property: identical contents, or a ValueError that names ``path``."""
    try:
        got = CONTENTS[kind](FILES[kind][1](path))
    except ValueError as exc:
        assert str(path) in str(exc), exc
        return "refused"
    assert_same(got, original)
    return "identical"


@bounded(120)
@given(kind=st.sampled_from(sorted(FILES)), where=st.floats(0, 1, exclude_max=True), bit=st.integers(0, 7),
       structural=st.booleans(), near=st.integers(0, 130))
def test_a_single_bit_flip_loads_identically_or_is_refused_by_name(tmp_path, originals, kind, where, bit,
                                                                    structural, near):
    data, structure, original = originals[kind]
    pos = structure[int(where * len(structure))] + near if structural else int(where * len(data))
    pos = min(pos, len(data) - 1)
    flipped = bytearray(data)
    flipped[pos] ^= 1 << bit
    path = tmp_path / f"{kind}_flip.npz"
    path.write_bytes(bytes(flipped))
    load_or_refuse(kind, path, original)


@pytest.mark.parametrize("kind", sorted(FILES))
def test_every_flip_of_every_npy_header_length_loads_identically_or_is_refused(tmp_path, originals, kind):
    """Exhaustive over the 16 bits of HEADER_LEN in every member: the flips the random sampling above rarely
    reaches, and the ones that used to load shifted arrays (numpy parsed the shortened header and never reached
    the member's CRC-32)."""
    data, _, original = originals[kind]
    path = tmp_path / f"{kind}_hlen.npz"
    outcomes = set()
    for head in [m.start() for m in re.finditer(b"\x93NUMPY", data)]:
        for pos in (head + 8, head + 9):
            for bit in range(8):
                flipped = bytearray(data)
                flipped[pos] ^= 1 << bit
                path.write_bytes(bytes(flipped))
                outcomes.add(load_or_refuse(kind, path, original))
    assert outcomes == {"refused"}


@bounded(60)
@given(kind=st.sampled_from(sorted(FILES)), where=st.floats(0, 1, exclude_max=True), tail=st.integers(0, 300))
def test_a_truncated_file_is_refused_by_name(tmp_path, originals, kind, where, tail):
    data, _, original = originals[kind]
    length = max(0, len(data) - 1 - tail) if where < 0.3 else int(where * len(data))  # the end is the zip index
    path = tmp_path / f"{kind}_cut.npz"
    path.write_bytes(data[:length])
    assert load_or_refuse(kind, path, original) == "refused"


def test_the_shipped_files_load_and_the_unmodified_copy_is_identical(tmp_path, originals):
    for kind, (data, _, original) in originals.items():
        path = tmp_path / f"{kind}.npz"
        path.write_bytes(data)
        assert load_or_refuse(kind, path, original) == "identical"


# ---------------------------------------------------------------------------------------------- status packets
class ScriptedReplies(FakeSerialPort):
    """A port whose servo answers every request with the given bytes instead of its own status packet."""

    def __init__(self, reply: bytes, **kw):
        super().__init__(ids=(1,), **kw)
        self.reply = bytes(reply)

    def _reply(self, dxl_id, error, data, t_start):
        self._pending.extend((t_start, b) for b in self.reply)
        return t_start


GOAL = 123_456  # Goal Position the servo holds (the truth a reply may report)


def _bus(reply):
    port = ScriptedReplies(reply)
    port.servos[1].memory[116:120] = GOAL.to_bytes(4, "little", signed=True)
    return DynamixelBus(port, clock=port.clock.now, timeout=0.002, retries=1)


@bounded(150)
@given(st.one_of(st.binary(max_size=40),
                 st.binary(max_size=30).map(lambda b: P.HEADER + b"\x01" + b),           # a header and our ID
                 st.binary(min_size=5, max_size=5).map(lambda b: P.HEADER + bytes([1, 9, 0, 0x55, 0]) + b)))
def test_random_bytes_as_a_status_packet_never_yield_a_value(reply):
    bus = _bus(reply)
    with pytest.raises(P.DynamixelError):  # a timeout/CRC/format failure, or a device error: never a value
        bus.read_field(1, "goal_position")


@bounded(150)
@given(st.integers(0, 14), st.sampled_from(["xor", "drop", "insert"]), st.integers(1, 255))
def test_a_damaged_valid_reply_never_yields_a_wrong_value(pos, how, byte):
    good = bytearray(P.status_packet(1, 0, GOAL.to_bytes(4, "little", signed=True)))
    assert len(good) == 15
    if how == "xor":
        good[pos] ^= byte
    elif how == "drop":
        del good[pos]
    else:
        good.insert(pos, byte)
    bus = _bus(bytes(good))
    try:
        got = bus.read_field(1, "goal_position")
    except P.DynamixelError:
        return
    assert got == GOAL  # only an insertion before the header (leading garbage) may still be read, and read right
    assert how == "insert" and pos == 0
