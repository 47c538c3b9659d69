"""Property-based fuzzing of what cellctl reads from outside (issue 12): the campaign file,
the engine file, operator command payloads and recordings. The property: a clear refusal
(one line) or a valid result; never a traceback (any other exception), never a silently
absurd result. Example counts keep the whole file to a few seconds."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cellctl.campaign import demo_campaign_path, parse_campaign
from cellctl.errors import UserError
from simulator.engine_file import default_engine_path, load_engine
from simulator.errors import EngineFileError

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

HOSTILE_SCALARS = st.one_of(
    st.sampled_from([0, -1, 1, True, False, 1e308, -1e308, 1e-300, float("nan"), float("inf"),
                     -float("inf"), 2**63, "", "x" * 5000, "1e3", None]),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**20, 10**20), st.text(max_size=20),
)
HOSTILE = st.one_of(HOSTILE_SCALARS, st.lists(HOSTILE_SCALARS, max_size=4),
                    st.dictionaries(st.text(max_size=8), HOSTILE_SCALARS, max_size=3))


# ----------------------------------------------------------------------------- TOML writing
def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def to_toml(data: dict) -> str:
    """Any dict as TOML: every top-level key = an inline value (None values dropped)."""
    def drop_none(v):
        if isinstance(v, dict):
            return {k: drop_none(x) for k, x in v.items() if x is not None}
        if isinstance(v, list):
            return [drop_none(x) for x in v if x is not None]
        return v
    return "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in drop_none(data).items()) + "\n"


def leaf_paths(data, prefix=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from leaf_paths(v, (*prefix, k))
    elif isinstance(data, list) and data and not all(isinstance(x, (int, float, str)) for x in data):
        for i, v in enumerate(data):
            yield from leaf_paths(v, (*prefix, i))
    else:
        yield prefix


def mutated(data, path, value):
    out = json.loads(json.dumps(data))
    node = out
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return out


def one_line(exc: BaseException) -> None:
    text = str(exc)
    assert text and "\n" not in text and len(text) < 1000, text[:300]


def all_finite(obj) -> bool:
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(all_finite(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return all(all_finite(v) for v in obj)
    return True


# ----------------------------------------------------------------------------- campaign file
DEMO = tomllib.loads(demo_campaign_path().read_text())
DEMO.pop("engine", None)
DEMO_PATHS = [p for p in leaf_paths(DEMO) if p and p[0] not in ("name", "cell_id", "description", "state_dir")]


@pytest.fixture(scope="module")
def engine():
    return load_engine()


@FUZZ
@given(path=st.sampled_from(DEMO_PATHS), value=HOSTILE)
def test_campaign_file_is_refused_in_one_line_or_planned_finite(engine, path, value):
    from cellctl.preflight import build_plan

    text = to_toml(mutated(DEMO, path, value))
    try:
        camp = parse_campaign(text, "fuzz.toml")
        plan = build_plan(camp, engine)
        plan.check()  # what `cellctl plan` / `run` do with a failed pre-flight: one line
    except UserError as exc:
        one_line(exc)
        return
    assert math.isfinite(plan.total_s) and 0 < plan.total_s < 1e7
    for s in plan.sweeps:
        assert all_finite(s.__dict__ if hasattr(s, "__dict__") else s)


# ----------------------------------------------------------------------------- engine file
ENGINE = tomllib.loads(default_engine_path().read_text())
ENGINE_PATHS = [p for p in leaf_paths(ENGINE) if p and p[0] not in ("name", "description")]


@FUZZ
@given(path=st.sampled_from(ENGINE_PATHS), value=HOSTILE)
def test_engine_file_is_refused_in_one_line_or_all_finite(tmp_path_factory, path, value):
    f = tmp_path_factory.mktemp("eng") / "fuzz.toml"
    f.write_text(to_toml(mutated(ENGINE, path, value)))
    try:
        eng = load_engine(f)
    except EngineFileError as exc:
        one_line(exc)
        return
    dumped = eng.model_dump()
    assert all_finite(dumped)
    node = dumped
    for p in path:
        node = node[p]
    assert not isinstance(node, bool) or isinstance(value, bool)  # a number never became a bool
    assert isinstance(value, bool) == isinstance(node, bool)      # nor a bool a number


# ----------------------------------------------------------------------------- command payloads
class _Payload:
    def __init__(self, raw: bytes):
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


JSON_VALUES = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=30)),
                           lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                   st.dictionaries(st.text(max_size=12), inner, max_size=5)),
                           max_leaves=30)
PAYLOADS = st.one_of(
    st.binary(max_size=6000),
    JSON_VALUES.map(lambda v: json.dumps(v).encode()),
    st.fixed_dictionaries({}, optional={"credential": JSON_VALUES, "reason": JSON_VALUES,
                                        "client": JSON_VALUES}).map(lambda v: json.dumps(v).encode()),
)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(raw=PAYLOADS)
def test_command_payload_is_a_valid_command_or_a_refusal(raw):
    from cellctl.status import _decode

    try:
        msg = _decode(_Payload(raw))
    except ValueError as exc:
        one_line(exc)
        return
    assert isinstance(msg, dict) and set(msg) <= {"credential", "reason", "client"}
    assert all(isinstance(v, str) for v in msg.values())


# ----------------------------------------------------------------------------- recordings
@pytest.fixture(scope="module")
def recording():
    from sweeps.observers.lumped_model import lumped_sweep_recording

    return lumped_sweep_recording(t_ramp_s=6.0, t_low_s=2.0, t_high_s=2.0, sample_rate_hz=200.0,
                                  noise={"p_im_pa": 50.0, "mdot_maf_kg_s": 1e-5})


CHANNELS = ["mdot_maf_kg_s", "p_im_pa", "p2_pa", "p1_pa", "t_im_k", "t1_k", "t2_k", "speed_rpm", "p_amb_pa"]
MUTATIONS = st.one_of(
    st.tuples(st.just("scale"), st.sampled_from(CHANNELS), st.sampled_from([0.0, -1.0, 1e-3, 0.5, 1.02, 3.0, 1e3])),
    st.tuples(st.just("constant"), st.sampled_from(CHANNELS), st.sampled_from([0.0, 1.0, 1e5, 300.0])),
    st.tuples(st.just("nan_at"), st.sampled_from(CHANNELS), st.floats(0, 1)),
    st.tuples(st.just("truncate"), st.just(""), st.floats(0, 1)),
    st.tuples(st.just("reverse_time"), st.just(""), st.just(0.0)),
    st.tuples(st.just("geometry"), st.sampled_from(["displacement_m3", "volumes_m3"]),
              st.sampled_from([0.0, -1.0, 1e-12, 1e3, float("nan")])),
)


def _apply(df, mutation):
    kind, channel, x = mutation
    out = df.copy()
    out.attrs = json.loads(json.dumps(df.attrs, default=float))
    if kind == "scale":
        out[channel] = out[channel] * x
    elif kind == "constant":
        out[channel] = x
    elif kind == "nan_at":
        out.loc[out.index[int(x * (len(out) - 1))], channel] = float("nan")
    elif kind == "truncate":
        out = out.iloc[: max(1, int(x * len(out)))].copy()
        out.attrs = df.attrs
    elif kind == "reverse_time":
        out["time_s"] = out["time_s"].to_numpy()[::-1]
    elif kind == "geometry":
        md = out.attrs["metadata"]
        md[channel] = x if channel == "displacement_m3" else [x, x, x]
    return out


@FUZZ
@given(mutations=st.lists(MUTATIONS, min_size=1, max_size=2))
def test_recording_is_refused_with_a_reason_or_gives_a_plausible_result(recording, mutations):
    from sweeps.analysis import ETA_V_PLAUSIBLE, analyze_sweep
    from sweeps.errors import RecordingError, SweepDefinitionError

    df = recording
    for m in mutations:
        df = _apply(df, m)
    try:
        res = analyze_sweep(df)
    except (RecordingError, SweepDefinitionError) as exc:
        one_line(exc)
        return
    dra = res.curves["observer"]["dra"]
    finite = dra[np.isfinite(dra)]
    assert finite.size > 0
    assert ETA_V_PLAUSIBLE[0] <= float(np.median(finite)) <= ETA_V_PLAUSIBLE[1]
    assert math.isfinite(res.quality.hysteresis_rms_pct) and res.quality.hysteresis_rms_pct < 1000.0
