"""cdpr_common.cdr encoders (published messages as CDR bytes) and the JointState / CollisionEvent
decoders, against rclpy's own (de)serialization.

rclpy leaves CDR padding bytes uninitialised, so encoders are checked by decoding: the bytes an
encoder writes, decoded by rclpy's deserialize_message, must equal the message built the normal
way (rclpy's generated __eq__ compares every field), on random values and frame ids of every
length mod 8 (the padding after the header differs with it). Decoders are checked like those of
test_cdr_state.py: same values bit for bit, or the same rejection with the same message.
"""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from cdpr_collision.detector import DetectionOutput
from cdpr_collision.detector_node import (
    cables_from_cdr,
    cables_from_msg,
    detection_from_cdr,
    detection_from_msg,
    detection_to_cdr,
    detection_to_msg,
)
from cdpr_common import cdr
from cdpr_common.messages import (
    InvalidMessage,
    bounds_to_msg,
    ns_to_stamp,
    state_to_msg,
    tensions_to_msg,
    wrench_stamped_to_msg,
)
from cdpr_control.controller_node import controller_status_cdr, controller_status_msg, reference_msg
from cdpr_msgs.msg import (
    CableTensions,
    CollisionEvent,
    ControllerStatus,
    PlatformReference,
    PlatformState,
    TensionBounds,
)

RNG = np.random.default_rng(16)
FRAMES = ["w" * n for n in range(17)]  # every frame_id length mod 8, twice


def _decoded(raw: bytes, kind: type):
    assert isinstance(raw, bytes)
    return deserialize_message(raw, kind)


def _stamp() -> int:
    return int(RNG.integers(0, 2**40))


@pytest.mark.parametrize("frame_id", FRAMES)
def test_state_and_wrench_and_tensions_decode_to_the_normal_messages(frame_id):
    for _ in range(10):
        stamp = _stamp()
        x = RNG.normal(size=12) * 3
        assert _decoded(cdr.state_to_cdr(x, stamp, frame_id), PlatformState) == state_to_msg(x, stamp, frame_id)
        w = RNG.normal(size=6) * 100
        assert _decoded(cdr.wrench_stamped_to_cdr(w, stamp, frame_id), WrenchStamped) == wrench_stamped_to_msg(
            w, stamp, frame_id
        )
        t = RNG.uniform(0, 500, int(RNG.integers(0, 11)))
        expected = tensions_to_msg(t, stamp)
        expected.header.frame_id = frame_id
        assert _decoded(cdr.tensions_to_cdr(t, stamp, frame_id), CableTensions) == expected


@pytest.mark.parametrize("frame_id", FRAMES)
def test_bounds_decode_to_the_normal_message(frame_id):
    for _ in range(20):
        sizes = RNG.integers(0, 11, 3)
        lower, upper, held = (RNG.uniform(0, 400, n) for n in sizes)
        held_arg = None if RNG.random() < 0.3 else held
        args = (lower, upper, _stamp(), int(RNG.integers(0, 256)), int(RNG.integers(0, 256)), float(RNG.normal()))
        kwargs = dict(limited=bool(RNG.random() < 0.5), feasible_limit=float(RNG.normal() * 50), upper_held=held_arg)
        expected = bounds_to_msg(*args, **kwargs)
        expected.header.frame_id = frame_id
        got = _decoded(cdr.bounds_to_cdr(*args, **kwargs, frame_id=frame_id), TensionBounds)
        assert got == expected
        # and our own decoder reads what our encoder wrote (the controller/allocator path)
        raw = cdr.bounds_to_cdr(*args, **kwargs, frame_id=frame_id)
        assert cdr.stamp_from_cdr(raw, "tension_bounds", "TensionBounds") == args[2]


class _Out:
    """A ControlOutput-like record with random fields (error/proposal of random sizes)."""

    def __init__(self, rng):
        self.lyapunov, self.lyapunov_rate, self.lyapunov_bound, self.slack = rng.normal(size=4)
        self.error = rng.normal(size=int(rng.integers(0, 13)))
        self.qp_status = int(rng.integers(0, 5))
        self.solve_time = float(rng.uniform(0, 1e-3))
        self.tensions_proposal = rng.uniform(0, 500, int(rng.integers(0, 9)))
        self.wrench = rng.normal(size=6) * 100
        self.iterations = int(rng.integers(0, 2**32))


@pytest.mark.parametrize("name", ["", "p", "pid", "clf_qp", "res_iss_clf_qp", "res_iss_clf_qp_do", "x" * 13])
def test_controller_status_and_reference_decode_to_the_normal_messages(name):
    for _ in range(20):
        out, stamp = _Out(RNG), _stamp()
        assert _decoded(controller_status_cdr(name, out, stamp), ControllerStatus) == controller_status_msg(
            name, out, stamp
        )
        y = [RNG.normal(size=6) for _ in range(3)]
        assert _decoded(cdr.reference_to_cdr(*y, stamp), PlatformReference) == reference_msg(*y, stamp)
    stale = ControllerStatus(controller=name, qp_status=ControllerStatus.QP_STALE_INPUT)
    stale.header.stamp, stale.header.frame_id = ns_to_stamp(12_000_000), "world"
    raw = cdr.controller_status_to_cdr(name, 12_000_000, qp_status=ControllerStatus.QP_STALE_INPUT)
    assert _decoded(raw, ControllerStatus) == stale


def _random_detection(rng, m: int) -> DetectionOutput:
    return DetectionOutput(
        stamp=_stamp(),
        in_collision=bool(rng.random() < 0.5),
        cable=int(rng.integers(0, m + 1)),
        kind=int(rng.integers(0, 4)),
        onset=int(rng.integers(0, 2**40)),
        end=int(rng.integers(0, 2**40)),
        residual=rng.normal(size=m) * 1e-3,
        wrench_residual=rng.normal(size=6),
    )


def test_collision_encode_decodes_to_the_normal_message_and_round_trips():
    for m in range(0, 11):
        for _ in range(10):
            det = _random_detection(RNG, m)
            raw = detection_to_cdr(det, det.stamp)
            assert _decoded(raw, CollisionEvent) == detection_to_msg(det, det.stamp)
            stamp, back = detection_from_cdr(raw, m)
            ref = detection_from_msg(deserialize_message(raw, CollisionEvent), m)
            assert stamp == det.stamp == back.stamp == ref.stamp
            assert (back.in_collision, back.cable, back.kind, back.onset, back.end) == (
                ref.in_collision,
                ref.cable,
                ref.kind,
                ref.onset,
                ref.end,
            )
            assert back.residual.tobytes() == ref.residual.tobytes() == det.residual.tobytes()
            assert back.wrench_residual.tobytes() == ref.wrench_residual.tobytes()


def _verdict(convert, *args):
    """('ok', bytes of the results) or ('rejected', message) of a conversion."""
    try:
        result = convert(*args)
    except InvalidMessage as exc:
        return "rejected", str(exc)
    if isinstance(result, DetectionOutput):
        result = (result.residual, result.wrench_residual, np.array([result.cable, result.kind, result.onset]))
    return "ok", b"".join(np.asarray(r).tobytes() for r in result)


def _random_collision_msg(rng) -> CollisionEvent:
    msg = CollisionEvent()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(-5, 2**31 - 1)), int(rng.integers(0, 2**32 - 1))
    msg.header.frame_id = "w" * int(rng.integers(0, 12))
    msg.in_collision = bool(rng.random() < 0.5)
    msg.cable, msg.kind = int(rng.integers(0, 12)), int(rng.integers(0, 6))
    msg.onset.sec, msg.onset.nanosec = int(rng.integers(-5, 2**31 - 1)), int(rng.integers(0, 2**32 - 1))
    msg.end.sec, msg.end.nanosec = int(rng.integers(-5, 2**31 - 1)), int(rng.integers(0, 2**32 - 1))
    residual = rng.normal(size=8 if rng.random() < 0.6 else int(rng.integers(0, 11))) * 1e-3
    wrench = rng.normal(size=6)
    for arr in (residual, wrench):
        if arr.size and rng.random() < 0.2:
            arr[rng.integers(arr.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e300])
    msg.residual, msg.wrench_residual = residual.tolist(), wrench.tolist()
    return msg


def test_collision_decode_rejects_what_detection_from_msg_rejects():
    kinds = set()
    for _ in range(500):
        raw = serialize_message(_random_collision_msg(RNG))
        expected = _verdict(detection_from_msg, deserialize_message(raw, CollisionEvent), 8)
        got = _verdict(lambda r, m: detection_from_cdr(r, m)[1], raw, 8)
        assert got == expected
        kinds.add(expected[1].split(":")[0] if expected[0] == "rejected" else "ok")
    assert {"ok", "collision.cable", "collision.kind", "collision.residual", "collision.wrench_residual"} <= kinds
    good = serialize_message(detection_to_msg(_random_detection(RNG, 8), 5))
    for cut in (3, 20, len(good) - 8, len(good) - 60):
        with pytest.raises(InvalidMessage, match=r"truncated|encapsulation"):
            detection_from_cdr(good[:cut], 8)


def _random_joint_state(rng, m: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(-5, 2**31 - 1)), int(rng.integers(0, 2**32 - 1))
    msg.header.frame_id = "w" * int(rng.integers(0, 12))
    names = [f"cable_{i + 1}" for i in range(m)]
    choice = rng.random()
    if choice < 0.2:
        names = []
    elif choice < 0.5:
        names = list(rng.permutation(names))
    elif choice < 0.6:
        names = names[:-1] + ["cable_x" * int(rng.integers(0, 3))]
    msg.name = names
    arrays = [rng.normal(size=m if rng.random() < 0.8 else int(rng.integers(0, 11))) for _ in range(3)]
    for arr in arrays:
        if arr.size and rng.random() < 0.15:
            arr[rng.integers(arr.size)] = rng.choice([np.nan, np.inf, -np.inf, 1e300])
    msg.position, msg.velocity, msg.effort = (a.tolist() for a in arrays)
    return msg


def test_cable_states_decode_equals_cables_from_msg_and_rejects_the_same():
    kinds = set()
    for _ in range(600):
        raw = serialize_message(_random_joint_state(RNG, 8))
        ref_msg = deserialize_message(raw, JointState)
        expected = _verdict(cables_from_msg, ref_msg, 8)
        got = _verdict(lambda r, m: cables_from_cdr(r, m)[1], raw, 8)
        assert got == expected
        kinds.add(expected[1].split(":")[0] if expected[0] == "rejected" else "ok")
        stamp = int(ref_msg.header.stamp.sec) * 1_000_000_000 + int(ref_msg.header.stamp.nanosec)
        assert cdr.stamp_from_cdr(raw, "cable_states", "JointState") == stamp
    assert {"ok", "cable_states.name", "cable_states.position", "cable_states.velocity", "cable_states.effort"} <= kinds
    good = serialize_message(_random_joint_state(np.random.default_rng(1), 8))
    for cut in (3, 24, 40, len(good) - 8):
        with pytest.raises(InvalidMessage, match=r"truncated|encapsulation"):
            cables_from_cdr(good[:cut], 8)


@pytest.mark.parametrize("frame_names", [0, 1, 5, 8])
def test_joint_state_encode_decodes_to_the_normal_message(frame_names):
    for _ in range(10):
        names = [f"c{'a' * int(RNG.integers(0, 9))}" for _ in range(frame_names)]
        arrays = [RNG.normal(size=int(RNG.integers(0, 9))) for _ in range(3)]
        stamp = _stamp()
        expected = JointState(name=names, position=arrays[0].tolist(), velocity=arrays[1].tolist())
        expected.effort = arrays[2].tolist()
        expected.header.stamp, expected.header.frame_id = ns_to_stamp(stamp), "world"
        assert _decoded(cdr.joint_state_to_cdr(names, *arrays, stamp), JointState) == expected


@pytest.mark.parametrize("frame_id", FRAMES)
def test_pose_stamped_encode_equals_the_pose_of_the_state_message(frame_id):
    from geometry_msgs.msg import PoseStamped

    for _ in range(10):
        x, stamp = RNG.normal(size=12), _stamp()
        state = state_to_msg(x, stamp, frame_id)
        assert _decoded(cdr.pose_stamped_to_cdr(x[:6], stamp, frame_id), PoseStamped) == PoseStamped(
            header=state.header, pose=state.pose
        )


@pytest.mark.parametrize("scenario", ["reference", "free"])
def test_wrap_state_encode_decodes_to_the_plant_message(scenario):
    """The plant's sim/wrap bytes (cdpr_sim.plant_node.wrap_state_cdr) decode to wrap_state_msg, on
    the simulator's own snapshots (with and without obstacle) and on randomised geometry."""
    from dataclasses import replace

    from cdpr_model.scenario import load_scenario
    from cdpr_msgs.msg import WrapState
    from cdpr_sim.plant_node import wrap_state_cdr, wrap_state_msg
    from cdpr_sim.simulator import PlantSimulator

    snap = PlantSimulator(load_scenario(scenario)).wrap_snapshot()
    assert (snap.obstacle is None) == (scenario == "free")
    snaps = [snap]
    for _ in range(20):
        m = int(RNG.integers(0, 9))
        geometry = replace(
            snap.geometry,
            wrapped=RNG.random(m) < 0.5,
            length=RNG.uniform(0, 5, m),
            straight_length=RNG.uniform(0, 5, m),
            point_c=RNG.normal(size=(m, 3)),
            point_d=RNG.normal(size=(m, 3)),
        )
        snaps.append(replace(snap, geometry=geometry, obstacle_force=RNG.normal(size=3)))
    for s in snaps:
        stamp = _stamp()
        assert _decoded(wrap_state_cdr(s, stamp), WrapState) == wrap_state_msg(s, stamp)


BAD_VALUES = (np.nan, np.inf, -np.inf, 1e300)


def _verdict_with_stamp(decode, raw):
    """('ok', stamp, bytes of the values) or ('rejected', message) of a cdr decoder."""
    try:
        stamp, value = decode(raw)
    except InvalidMessage as exc:
        return "rejected", str(exc)
    if isinstance(value, DetectionOutput):
        value = (value.residual, value.wrench_residual, np.array([value.cable, value.kind, value.onset, value.end]))
    elif isinstance(value, np.ndarray):
        value = (value,)
    return "ok", stamp, b"".join(np.asarray(v).tobytes() for v in value)


def test_fast_paths_take_the_stack_layouts_and_decide_like_the_general_decoders():
    """The fast paths (one struct unpack of the layouts the stack's nodes publish: little-endian,
    8 cables, names cable_1..cable_8 in order) are taken for those messages, and every verdict
    equals rclpy's deserialization + the message validators: each value position set to NaN,
    +-inf or a huge value, a cable or kind out of range, held above upper, lower above upper.
    Other layouts (permuted names, other sizes) are left to the general decoders (None)."""
    from cdpr_common.cdr import bounds_from_cdr, state_from_cdr, wrench_from_cdr
    from cdpr_common.messages import bounds_from_msg, state_from_msg, wrench_from_msg

    rng = np.random.default_rng(21)
    names = [f"cable_{i + 1}" for i in range(8)]
    stamp = 123_456_789_012

    def agree(raw, decode, reference):
        got, expected = _verdict_with_stamp(decode, raw), _verdict_with_stamp(reference, raw)
        assert got == expected
        return got[0]

    # cable_states
    arrays = [rng.normal(size=8), rng.normal(size=8), rng.uniform(0, 400, 8)]
    raw = cdr.joint_state_to_cdr(names, *arrays, stamp)
    assert cdr.cable_values_from_cdr(raw, 8) is not None
    for other in (cdr.joint_state_to_cdr(names[::-1], *arrays, stamp), cdr.joint_state_to_cdr([], *arrays, stamp)):
        assert cdr.cable_values_from_cdr(other, 8) is None
    assert cdr.cable_values_from_cdr(cdr.joint_state_to_cdr(names, arrays[0][:7], *arrays[1:], stamp), 8) is None

    def cables_ref(r):
        msg = deserialize_message(r, JointState)
        return int(msg.header.stamp.sec) * 1_000_000_000 + msg.header.stamp.nanosec, cables_from_msg(msg, 8)

    verdicts = []
    for k in range(24):
        for bad in BAD_VALUES:
            values = [a.copy() for a in arrays]
            values[k // 8][k % 8] = bad
            verdicts.append(
                agree(cdr.joint_state_to_cdr(names, *values, stamp), lambda r: cables_from_cdr(r, 8), cables_ref)
            )
    assert agree(raw, lambda r: cables_from_cdr(r, 8), cables_ref) == "ok" and set(verdicts) == {"rejected"}

    # collision
    det = _random_detection(rng, 8)
    raw = detection_to_cdr(det, stamp)
    assert cdr.collision_values_from_cdr(raw, 8) is not None
    assert cdr.collision_values_from_cdr(raw, 7) is None

    def collision_ref(r):
        msg = deserialize_message(r, CollisionEvent)
        return int(msg.header.stamp.sec) * 1_000_000_000 + msg.header.stamp.nanosec, detection_from_msg(msg, 8)

    verdicts = [agree(raw, lambda r: detection_from_cdr(r, 8), collision_ref)]
    for k in range(14):
        for bad in BAD_VALUES:
            residual, wrench = det.residual.copy(), det.wrench_residual.copy()
            (residual if k < 8 else wrench)[k % 8 if k < 8 else k - 8] = bad
            raw = cdr.collision_to_cdr(stamp, True, 1, 1, 5, 9, residual, wrench)
            verdicts.append(agree(raw, lambda r: detection_from_cdr(r, 8), collision_ref))
    for cable, kind in ((9, 1), (8, 1), (0, 4), (2, 3)):
        raw = cdr.collision_to_cdr(stamp, True, cable, kind, 5, 9, det.residual, det.wrench_residual)
        verdicts.append(agree(raw, lambda r: detection_from_cdr(r, 8), collision_ref))
    assert verdicts[0] == "ok" and verdicts.count("ok") == 3  # the valid one, cable 8 kind 1, cable 2 kind 3

    # tension bounds, with and without upper_held
    def bounds_ref(r):
        msg = deserialize_message(r, TensionBounds)
        return int(msg.header.stamp.sec) * 1_000_000_000 + msg.header.stamp.nanosec, bounds_from_msg(msg, 8)

    lower, upper = rng.uniform(0, 50, 8), rng.uniform(100, 400, 8)
    for held in (None, upper - 1.0):
        raw = cdr.bounds_to_cdr(lower, upper, stamp, 2, 1, 0.5, False, 0.0, held)
        assert agree(raw, lambda r: bounds_from_cdr(r, 8), bounds_ref) == "ok"
        fields = [lower, upper] + ([] if held is None else [held])
        for k in range(8 * len(fields)):
            for bad in (*BAD_VALUES, 450.0, -1.0):  # 450: above upper (held), -1: lower above nothing
                values = [f.copy() for f in fields]
                values[k // 8][k % 8] = bad
                raw = cdr.bounds_to_cdr(
                    values[0], values[1], stamp, 2, 1, 0.5, False, 0.0, values[2] if held is not None else None
                )
                agree(raw, lambda r: bounds_from_cdr(r, 8), bounds_ref)
        swapped = cdr.bounds_to_cdr(upper, lower, stamp, 2, 1, 0.5, False, 0.0, held)
        assert agree(swapped, lambda r: bounds_from_cdr(r, 8), bounds_ref) == "rejected"

    # state (the quaternion is not validated, by either decoder) and wrench
    x = rng.normal(size=12)
    for k in range(16):
        for bad in BAD_VALUES:
            raw = bytearray(cdr.state_to_cdr(x, stamp))
            offset = len(raw) - 8 * (16 - k)
            raw[offset : offset + 8] = np.float64(bad).tobytes()
            verdict = agree(
                bytes(raw), state_from_cdr, lambda r: (stamp, state_from_msg(deserialize_message(r, PlatformState)))
            )
            assert verdict == ("ok" if 3 <= k < 7 else "rejected")
    w = rng.normal(size=6)
    for k in range(6):
        for bad in BAD_VALUES:
            values = w.copy()
            values[k] = bad
            raw = cdr.wrench_stamped_to_cdr(values, stamp)
            assert (
                agree(
                    raw,
                    wrench_from_cdr,
                    lambda r: (
                        stamp,
                        wrench_from_msg(deserialize_message(r, WrenchStamped).wrench, "wrench_cmd.wrench"),
                    ),
                )
                == "rejected"
            )
