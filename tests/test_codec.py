"""The wire codec: every message round-trips, and every kind of bad input gives one clear error."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest

from common.contract import codec

from common.contract import messages
from common.contract.codec import DecodeError


def sample_messages() -> list:
    """One realistic instance of every message type."""
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.1, 30, 1081).astype(np.float32)
    ranges[[3, 7, 11]] = [np.inf, -np.inf, np.nan]
    shape = messages.Shape(kind="polygon", points=np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 2.0]]))
    circle = messages.Shape(kind="circle", x=1.0, y=2.0, r=1.5)
    instr = messages.Instruction(id="i1", hid="h1", kind="avoid", op="add", shape=shape, ttl_s=30.0, stamp=4.0)
    track = messages.PersonTrack(track_id=3, x=1.0, y=2.0, vx=0.1, vy=-0.2, confidence=0.9, state="confirmed",
                                 last_detection=5.0, partner=True)
    pose = messages.Pose2D(stamp=1.0, x=1.0, y=2.0, theta=0.5)
    state = messages.EpisodeState(stamp=1.0, episode_id="e1", phase="running")
    return [
        messages.Clock(stamp=1.5, speed=4.0),
        messages.LaserScan(stamp=1.0, angle_min=-2.356, angle_max=2.356, angle_increment=4.712 / 1080, range_min=0.1,
                           range_max=30.0, ranges=ranges),
        pose,
        messages.Odometry(stamp=1.0, x=0.0, y=0.0, theta=0.0, v=0.3, w=0.1),
        messages.Twist(stamp=1.0, v=0.2, w=-0.1),
        messages.HumanCommand(stamp=1.0, vx=0.5, vy=0.5),
        messages.EStop(stamp=1.0, latched=True, source="hmi", reason="button"),
        messages.PeopleTracks(stamp=1.0, tracks=[track], partner_id=3, partner_seen=True),
        messages.PartnerChoice(stamp=1.0, track_id=3, source="hmi"),
        messages.ExplorationMap(stamp=1.0, grid_hash="abc", explored=np.array([0, 1, 3], np.uint8),
                                claimed=np.zeros(3, np.uint8), progress=0.5, contributions={"robot": 0.3}),
        messages.TeamObservations(stamp=1.0, rid="r2", grid_hash="abc", n_cells=10, observed=np.packbits(np.ones(10, bool)),
                                  episode_id="ep1"),
        messages.RewardField(stamp=1.0, grid_hash="abc", reward=np.ones(3, np.float32),
                             observability=np.ones(3, np.float32), isolation=np.ones(3, np.float32)),
        messages.Path(stamp=1.0, points=np.array([[0.0, 0.0], [1.0, 1.0]]), cost=3.0, length_m=1.41, goal_kind="search"),
        messages.PlannerTree(stamp=1.0, nodes=np.zeros((4, 2), np.float32), parents=np.array([-1, 0, 0, 1], np.int32)),
        messages.SourceSet(stamp=1.0, sources=[messages.SourceInfo(sid="s1", model="gaussian", sign="repulsive", policy="both",
                                                                  nature="cumulative", amplitude=2.0, shape=circle,
                                                                  params={"sigma": 0.5})]),
        messages.PlannerStats(stamp=1.0, nodes=2000, plan_time_s=0.04),
        instr,
        messages.InstructionSet(stamp=1.0, hid="h1", instructions=[instr]),
        messages.InstructionStatus(stamp=1.0, instruction_id="i1", consumer="planner", state="refused", reason="outside"),
        messages.Proposal(stamp=1.0, id="r1-prop1", rid="r1", state="open", robot_part=shape, person_part=shape,
                          says="I'll take the east part, you take the west", ttl_s=30.0, robot_cells=10, person_cells=12),
        messages.ProposalAnswer(stamp=1.0, proposal_id="r1-prop1", hid="h1", answer="redraw", shape=shape),
        messages.ProposalAnswer(stamp=1.0, proposal_id="r1-prop1", hid="h1", answer="accept"),
        messages.ProposalStatus(stamp=1.0, proposal_id="r1-prop1", hid="h1", answer="accept", state="refused",
                                reason="no longer open"),
        messages.Truth(stamp=1.0, robot=pose, people=[messages.PersonTruth(pid="partner", x=1, y=1, theta=0, vx=0, vy=0,
                                                                            is_partner=True)],
                       grid_hash="abc", explored=np.zeros(3, np.uint8), object_xy=np.array([1.0, 2.0])),
        state,
        messages.ControlRequest(op="reset", origin="A", seed=3),
        messages.ControlReply(ok=True, message="reset", state=state),
        messages.Heartbeat(stamp=1.7e9, service="planner", instance="r1", pid=4242, launch="3f2a9c1d7b6e", turns=1200, handled=300, core_errors=1),
        messages.MapData(stamp=0.0, name="m", resolution=0.1, origin_x=0.0, origin_y=0.0,
                         free=np.ones((3, 4), np.uint8), origins={"A": [1.0, 1.0, 0.0]}),
    ]


def sample(cls):
    return next(m for m in sample_messages() if type(m) is cls)


def test_every_message_type_has_a_sample():
    names = {type(m).__name__ for m in sample_messages()}
    top_level = set(codec.MESSAGE_TYPES) - {"PersonTrack", "Shape", "SourceInfo", "PersonTruth"}
    assert top_level <= names, f"add samples for {sorted(top_level - names)}"


def _equal(a, b) -> bool:
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_equal(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and math.isnan(a):
        return isinstance(b, float) and math.isnan(b)
    return a == b


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    back = codec.decode(codec.encode(msg), type(msg))
    assert _equal(msg, back)


def _wire(msg) -> dict:
    return msgpack.unpackb(codec.encode(msg))


def _twist_with(**fields) -> bytes:
    raw = _wire(messages.Twist(stamp=1.0, v=0.0, w=0.0))
    raw.update(fields)
    return msgpack.packb(raw)


def test_wrong_type_names_the_field():
    with pytest.raises(DecodeError, match=r"Twist\.v: expected a number, got str"):
        codec.decode(_twist_with(v="fast"), messages.Twist)


def test_nan_and_inf_rejected_where_finite():
    with pytest.raises(DecodeError, match=r"Twist\.w: nan is not a finite number"):
        codec.decode(_twist_with(w=math.nan), messages.Twist)
    with pytest.raises(DecodeError, match=r"Twist\.v: inf"):
        codec.decode(_twist_with(v=math.inf), messages.Twist)


def test_nonfinite_allowed_where_declared():
    scan = sample(messages.LaserScan)
    back = codec.decode(codec.encode(scan), messages.LaserScan)
    assert np.isinf(back.ranges[3]) and np.isnan(back.ranges[11])


def test_non_finite_array_rejected():
    reward = messages.RewardField(stamp=0.0, grid_hash="h", reward=np.array([1.0, np.nan], np.float32))
    with pytest.raises(DecodeError, match=r"RewardField\.reward: contains non-finite"):
        codec.decode(codec.encode(reward), messages.RewardField)


def test_wrong_shape_rejected():
    path = messages.Path(stamp=0.0, points=np.zeros((3, 3)))
    with pytest.raises(DecodeError, match=r"Path\.points: shape \(3, 3\), expected \(<=200001, 2\)"):
        codec.decode(codec.encode(path), messages.Path)


def test_wrong_dtype_and_byte_count_rejected():
    raw = _wire(messages.PlannerTree(stamp=0.0, parents=np.zeros(3, np.int32)))
    raw["parents"][0] = "<i8"
    with pytest.raises(DecodeError, match=r"PlannerTree\.parents: dtype"):
        codec.decode(msgpack.packb(raw), messages.PlannerTree)
    raw = _wire(messages.PlannerTree(stamp=0.0, parents=np.zeros(3, np.int32)))
    raw["parents"][2] = raw["parents"][2][:-1]
    with pytest.raises(DecodeError, match=r"bytes for shape"):
        codec.decode(msgpack.packb(raw), messages.PlannerTree)


def test_unknown_enum_rejected():
    instr = sample(messages.Instruction)
    raw = _wire(instr)
    raw["kind"] = "teleport"
    with pytest.raises(DecodeError, match=r"Instruction\.kind: 'teleport' is not one of 'go_to'"):
        codec.decode(msgpack.packb(raw), messages.Instruction)


def test_nested_errors_name_the_path():
    tracks = sample(messages.PeopleTracks)
    raw = _wire(tracks)
    raw["tracks"][0]["x"] = math.nan
    with pytest.raises(DecodeError, match=r"PeopleTracks\.tracks\[0\]\.x"):
        codec.decode(msgpack.packb(raw), messages.PeopleTracks)


def test_missing_field_and_wrong_message_type():
    raw = _wire(messages.Twist(stamp=1.0, v=0.0, w=0.0))
    del raw["v"]
    with pytest.raises(DecodeError, match=r"Twist\.v: missing"):
        codec.decode(msgpack.packb(raw), messages.Twist)
    with pytest.raises(DecodeError, match=r"payload is a 'Twist' message"):
        codec.decode(codec.encode(messages.Twist(stamp=1.0, v=0.0, w=0.0)), messages.Pose2D)


def test_schema_version_mismatch_rejected():
    raw = _wire(messages.Twist(stamp=1.0, v=0.0, w=0.0))
    raw["_v"] = 99
    with pytest.raises(DecodeError, match=r"schema version 99"):
        codec.decode(msgpack.packb(raw), messages.Twist)


def test_truncated_bytes_rejected():
    data = codec.encode(sample(messages.LaserScan))
    for cut in (1, 10, len(data) // 2, len(data) - 1):
        with pytest.raises(DecodeError):
            codec.decode(data[:cut], messages.LaserScan)


def test_random_bytes_never_escape_as_another_error():
    rng = np.random.default_rng(1)
    for _ in range(500):
        data = rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
        with pytest.raises(DecodeError):
            codec.decode(data, messages.PeopleTracks)


def test_scan_consistency_check():
    scan = sample(messages.LaserScan)
    assert scan.consistency_error() == ""
    bad = dataclasses.replace(scan, ranges=scan.ranges[:500])
    assert "500 beams" in bad.consistency_error()


# --- limits ---------------------------------------------------------------------------------------

def test_every_variable_size_field_declares_a_limit():
    """A str, list, dict or variable array without a limit would be an error at first use: none has one missing."""
    for cls in codec.MESSAGE_TYPES.values():
        declared = codec.limits(cls)
        for f in dataclasses.fields(cls):
            if "array" in f.metadata or f.type in ("str", "dict") or str(f.type).startswith(("list", "dict")):
                assert f.name in declared, f"{cls.__name__}.{f.name}"
        assert 0 < codec.max_payload(cls) < 200_000_000


def test_a_field_without_a_limit_is_refused_when_its_class_is_used():
    @codec.message(1)
    class Unbounded:
        name: str

    try:
        with pytest.raises(TypeError, match=r"Unbounded\.name: a str field has no size limit"):
            codec.encode(Unbounded(name="x"))
    finally:
        del codec.MESSAGE_TYPES["Unbounded"]


def test_a_megabyte_id_is_refused_and_the_error_stays_short():
    raw = _wire(sample(messages.Instruction))
    raw["id"] = "a" * 1_000_000
    with pytest.raises(DecodeError, match=r"Instruction: payload of 1000\d+ bytes, at most 2\d\d\d for this type"):
        codec.decode(msgpack.packb(raw), messages.Instruction)
    raw["id"] = "a" * 65
    with pytest.raises(DecodeError, match=r"Instruction\.id: 65 characters, at most 64"):
        codec.decode(msgpack.packb(raw), messages.Instruction)
    raw["id"], raw["kind"] = "a", "k" * 100
    with pytest.raises(DecodeError, match=r"Instruction\.kind: 'kkkk") as err:
        codec.decode(msgpack.packb(raw), messages.Instruction)
    assert len(str(err.value)) < 200, "a hostile value is shown shortened"


def test_a_polygon_beyond_its_limit_is_refused():
    instr = sample(messages.Instruction)
    big = dataclasses.replace(instr, shape=messages.Shape(kind="polygon", points=np.zeros((100_000, 2))))
    with pytest.raises(DecodeError, match=r"Instruction: payload of 1600\d+ bytes"):
        codec.decode(codec.encode(big), messages.Instruction)
    bigger = dataclasses.replace(instr, shape=messages.Shape(kind="polygon", points=np.zeros((65, 2))))
    with pytest.raises(DecodeError, match=r"Instruction\.shape\.points: shape \(65, 2\), expected \(<=64, 2\)"):
        codec.decode(codec.encode(bigger), messages.Instruction)


def test_lists_and_dicts_beyond_their_limits_are_refused():
    track = sample(messages.PeopleTracks).tracks[0]
    crowd = messages.PeopleTracks(stamp=0.0, tracks=[track] * (messages.MAX_PEOPLE + 1))
    with pytest.raises(DecodeError, match=r"PeopleTracks\.tracks: 257 items, at most 256"):
        codec.decode(codec.encode(crowd), messages.PeopleTracks)
    belief = dataclasses.replace(sample(messages.ExplorationMap), contributions={f"k{i}": 0.0 for i in range(9)})
    with pytest.raises(DecodeError, match=r"contributions: 9 entries, at most 8"):
        codec.decode(codec.encode(belief), messages.ExplorationMap)
    belief = dataclasses.replace(sample(messages.ExplorationMap), contributions={"k" * 65: 0.0})
    with pytest.raises(DecodeError, match=r"contributions key: 65 characters, at most 64"):
        codec.decode(codec.encode(belief), messages.ExplorationMap)
    grid = dataclasses.replace(sample(messages.MapData), origins={"A": [0.0] * 33})
    with pytest.raises(DecodeError, match=r"origins\['A'\]: 33 items, at most 32"):
        codec.decode(codec.encode(grid), messages.MapData)


def test_limits_are_data_a_fuzzer_can_read():
    scan = codec.limits(messages.LaserScan)
    assert scan["ranges"].max_shape == (messages.MAX_BEAMS,) and scan["frame_id"].max_len == messages.MAX_NAME
    assert codec.limits(messages.Shape)["points"].max_shape == (messages.MAX_POLYGON_POINTS, 2)
    assert codec.limits(messages.MapData)["origins"] == codec.Limits(max_len=messages.MAX_ORIGINS, key_len=messages.MAX_ID,
                                                                      item_len=messages.MAX_PARAMS)
    # A message at every limit still decodes: the limits are what is accepted, not less.
    at_limit = messages.Instruction(id="i" * messages.MAX_ID, hid="h" * messages.MAX_ID, kind="avoid", op="add",
                                    shape=messages.Shape(kind="polygon", points=np.ones((messages.MAX_POLYGON_POINTS, 2))))
    data = codec.encode(at_limit)
    assert len(data) <= codec.max_payload(messages.Instruction)
    assert codec.decode(data, messages.Instruction).id == at_limit.id


def test_a_scan_whose_angles_imply_too_many_beams_is_inconsistent_not_an_overflow():
    """angle_min -1.8e308: (max - min) / increment is inf, which int() cannot take (found by fuzzing)."""
    scan = dataclasses.replace(sample(messages.LaserScan), angle_min=-1.7976931348623157e308)
    assert "beams" in scan.consistency_error()
    scan = dataclasses.replace(sample(messages.LaserScan), angle_min=-1e6, angle_max=1e6)
    assert "at most" in scan.consistency_error()



def test_a_place_far_beyond_any_map_is_refused_before_its_geometry_is_computed():
    import warnings

    far = np.array([[0.0, 0.0], [1e200, 0.0], [0.0, 1e200]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow in the geometry would raise here
        assert "more than 1e+06 m" in messages.Shape(kind="polygon", points=far).error()
        assert "more than 1e+06 m" in messages.Shape(kind="circle", x=2e6, y=0.0, r=1.0).error()
    assert messages.Shape(kind="polygon", points=np.array([[0.0, 0.0], [9e5, 0.0], [0.0, 9e5]])).error() == ""
