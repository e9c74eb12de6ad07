"""Parameters: ROS 2 params files (node-name keys, the /** wildcard) and `-p` overrides reach a
node built on evrr_msgs_py.params + runtime with the precedence rclpy 7.1.6 really applies,
and bad input stops the node before it starts (exit 2, a message naming the cause).

The precedence rule, established by experiment on rclpy 7.1.6 / rcl 9.2.8 (it is NOT
"node-specific beats wildcard beats file, -p beats all"):
  R1  Every override lives under a node key ('/**', 'param_node', '/param_node', ...). The
      keys matching the node are applied in the order each key FIRST appears on the command
      line (files in order, sections in document order); a later key overrides an earlier one.
      A node section therefore loses to a /** section that comes after it.
  R2  `-p name:=value` is an assignment to the '/**' key, `-p node:name:=value` to the 'node'
      key; within one key the later assignment on the command line wins. So `-p` after a file
      beats that file's /** value, but not a node section that came after the /** key, and
      `-p` before a file loses to it.
  R3  (ours, evrr_msgs_py.overrides) A `-p` that loses so, or whose value the node did not get,
      is refused: exit 2 naming the -p, the source that won and the form that works.
Practical consequence: keep /** and node-section parameters disjoint and give command-line
overrides of node-section parameters as `-p <node>:<name>:=value` after the files.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from evrr_msgs_py.params import ParameterConfigError, declare_parameters
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.parameter import Parameter

from tests.support.param_node import NODE_NAME, PARAMS_TOPIC, SPECS
from tests.support.ros_processes import NodeProcess, ros_env

NODE_MODULE = "tests.support.param_node"
SPEC = {s.name: s for s in SPECS}


def write_params(path: Path, sections: dict[str, dict]) -> Path:
    """A ROS 2 params file with the sections in the given order."""
    doc = {key: {"ros__parameters": params} for key, params in sections.items()}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def node_argv(*ros_args: str) -> list[str]:
    return [sys.executable, "-m", NODE_MODULE, *(["--ros-args", *ros_args] if ros_args else [])]


def parameters_of(proc: NodeProcess) -> dict:
    assert proc.wait_for_output("PARAMS ", 30), proc.output()
    line = next(x for x in proc.output().splitlines() if x.startswith("PARAMS "))
    return json.loads(line.removeprefix("PARAMS "))


# --------------------------------------------------------------------------- precedence
WILD_THEN_NODE = {"/**": {"a": "wild", "b": "wild"}, NODE_NAME: {"a": "node", "c": "node"}}
NODE_THEN_WILD = {NODE_NAME: {"a": "node", "c": "node"}, "/**": {"a": "wild", "b": "wild"}}
ONLY_WILD_C = {"/**": {"c": "file_wild"}}
ONLY_NODE_C = {NODE_NAME: {"c": "file_node"}}
PLAIN_THEN_SLASH = {NODE_NAME: {"a": "plain"}, f"/{NODE_NAME}": {"a": "slash"}}

# (case, [(file sections)], -p args before the files, -p args after, expected a, b, c)
PRECEDENCE = [
    ("defaults", [], [], [], ("default", "default", "default")),
    ("R1 node section after /** wins", [WILD_THEN_NODE], [], [], ("node", "wild", "node")),
    ("R1 /** after node section wins", [NODE_THEN_WILD], [], [], ("wild", "wild", "node")),
    ("R1 across files: later key wins", [ONLY_NODE_C, ONLY_WILD_C], [], [],
     ("default", "default", "file_wild")),
    ("R1 across files: reversed", [ONLY_WILD_C, ONLY_NODE_C], [], [],
     ("default", "default", "file_node")),
    ("R1 'name' and '/name' are separate keys", [PLAIN_THEN_SLASH], [], [],
     ("slash", "default", "default")),
    ("R2 -p after file: beats /**", [WILD_THEN_NODE], [], ["b:=cli"], ("node", "cli", "node")),
    ("R2 -p after file whose node section came first: beats all", [NODE_THEN_WILD], [],
     ["a:=cli", "c:=cli"], ("cli", "wild", "cli")),
    ("R2 node-qualified -p after the file beats its node section", [WILD_THEN_NODE], [],
     [f"{NODE_NAME}:a:=cli"], ("cli", "wild", "node")),
]


def test_params_files_and_overrides_follow_rclpy_precedence(node_process, tmp_path) -> None:
    failures = []
    for i, (case, files, before, after, expected) in enumerate(PRECEDENCE):
        args: list[str] = []
        for p in before:
            args += ["-p", p]
        for j, sections in enumerate(files):
            args += ["--params-file", str(write_params(tmp_path / f"case{i}_{j}.yaml", sections))]
        for p in after:
            args += ["-p", p]
        proc = node_process(node_argv(*args), name=f"precedence{i}")
        values = parameters_of(proc)
        got = (values["a"], values["b"], values["c"])
        assert proc.stop() == 0, proc.output()  # SIGINT: clean exit
        if got != expected:
            failures.append(f"{case}: {' '.join(args)} -> {got}, expected {expected}")
        # Parameters nobody set keep the table's defaults.
        assert values["rate_hz"] == SPEC["rate_hz"].default
    assert not failures, "\n".join(failures)


# R3: (case, files, -p before, -p after, words of the refusal)
LOST = [
    ("R2 a bare -p after the file loses to its later node section", [WILD_THEN_NODE], [],
     ["a:=cli", "b:=cli"], ["-p a:=cli is overridden by a = 'node' from the 'param_node' "
                            "section of", "use -p param_node:a:=cli"]),
    ("R2 -p before the file loses to it", [WILD_THEN_NODE], ["b:=cli"], [],
     ["-p b:=cli is overridden by b = 'wild' from the '/**' section of", "given after it"]),
]


@pytest.mark.parametrize("case", [c[0] for c in LOST])
def test_an_override_lost_to_precedence_is_refused(case, node_process, tmp_path) -> None:
    _, files, before, after, words = next(c for c in LOST if c[0] == case)
    args = [a for p in before for a in ("-p", p)]
    for j, sections in enumerate(files):
        args += ["--params-file", str(write_params(tmp_path / f"lost{j}.yaml", sections))]
    args += [a for p in after for a in ("-p", p)]
    proc = node_process(node_argv(*args), name="lost")
    _assert_rejected(proc, words, before_init=False)


def test_yaml_int_for_a_float_parameter_is_accepted(node_process, tmp_path) -> None:
    path = write_params(tmp_path / "p.yaml", {NODE_NAME: {"rate_hz": 500, "count": 7}})
    proc = node_process(node_argv("--params-file", str(path), "-p", "mode:=canopen"))
    values = parameters_of(proc)
    assert values["rate_hz"] == 500.0 and isinstance(values["rate_hz"], float)
    assert (values["count"], values["mode"]) == (7, "canopen")
    assert proc.stop() == 0


# --------------------------------------------------------------------------- bad input
# case: (file text, words the error must contain, whether it names the file). Errors about a
# parameter name the node and the parameter; rclpy merges the files, so not the file.
BAD_FILES = {
    "malformed YAML": ("param_node:\n  ros__parameters:\n    rate_hz: [1\n",
                       ["not valid YAML"], True),
    "no ros__parameters": ("param_node:\n  rate_hz: 5.0\n", ["'param_node'", "ros__parameters"],
                           True),
    "not a mapping": ("- just\n- a list\n", ["expected a mapping"], True),
    "unknown parameter": ("param_node:\n  ros__parameters:\n    rate_hzz: 5.0\n",
                          ["unknown parameter", "rate_hzz", "rate_hz"], False),
    "unknown parameter via /**": ("/**:\n  ros__parameters:\n    gain: 1.0\n",
                                  ["unknown parameter", "gain"], False),
    "wrong type": ("param_node:\n  ros__parameters:\n    count: many\n",
                   ["'count'", "must be int", "str"], False),
    "out of range": ("param_node:\n  ros__parameters:\n    rate_hz: 9000.0\n",
                     ["'rate_hz'", "9000", "[1, 5000] Hz"], False),
    "out of range via /**": ("/**:\n  ros__parameters:\n    count: -1\n",
                             ["'count'", "-1", "[0, 100]"], False),
    "not finite": ("param_node:\n  ros__parameters:\n    rate_hz: .nan\n",
                   ["'rate_hz'", "finite"], False),
}
# case: (ros args, words the error must contain, rejected before rclpy.init)
BAD_OVERRIDES = {
    "-p unknown": (["-p", "nope:=1"], ["unknown parameter", "nope"], False),
    "-p wrong type": (["-p", "enabled:=1"], ["'enabled'", "must be bool", "int"], False),
    "-p below range": (["-p", "rate_hz:=0.5"], ["'rate_hz'", "0.5", "[1, 5000] Hz"], False),
    "-p above range": (["-p", "count:=101"], ["'count'", "101", "[0, 100]"], False),
    "-p not a choice": (["-p", "mode:=ethercat"], ["'mode'", "ethercat", "sim, canopen"], False),
    # the last parameter of the table is bad: nothing before it may have been declared
    "-p last parameter bad": (["-p", "c:=3"], ["'c'", "must be str"], False),
    "-p unparsable": (["-p", "count:=[1"], ["count:=[1"], True),
    "missing params file": (["--params-file", "/nonexistent/evrr.yaml"],
                            ["/nonexistent/evrr.yaml", "no such file"], True),
}


def _assert_rejected(proc: NodeProcess, words: list[str], before_init: bool) -> None:
    """Exit 2, an error naming the cause, and the node never started: nothing declared, no
    publisher, no output. before_init: rejected before rclpy.init (so no node existed at all);
    otherwise the rcl node existed for the moment its parameter overrides were read."""
    code = proc.wait(30)
    output = proc.output()
    assert code == 2, output
    assert "error:" in output, output
    for word in words:
        assert word in output, (word, output)
    assert "Traceback" not in output, output
    assert "TRACE declared" not in output, "parameters were declared before the rejection"
    assert "TRACE publisher" not in output and "PARAMS " not in output, "the node started work"
    assert ("TRACE node_created" in output) is (not before_init), output


@pytest.mark.parametrize("case", list(BAD_FILES))
def test_bad_params_file_stops_before_start(case, node_process, tmp_path) -> None:
    text, words, names_file = BAD_FILES[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    proc = node_process(node_argv("--params-file", str(path)), name="bad_file")
    # File-level problems are caught by the pre-flight check before rclpy.init.
    _assert_rejected(proc, [*words, str(path) if names_file else f"'/{NODE_NAME}'"],
                     before_init=names_file)


@pytest.mark.parametrize("case", list(BAD_OVERRIDES))
def test_bad_override_stops_before_start(case, node_process) -> None:
    args, words, before_init = BAD_OVERRIDES[case]
    proc = node_process(node_argv(*args), name="bad_override")
    _assert_rejected(proc, words, before_init)


def test_a_good_start_traces_what_the_bad_ones_must_not(node_process) -> None:
    """Positive control for the trace assertions above."""
    proc = node_process(node_argv(), name="good")
    parameters_of(proc)
    assert proc.stop() == 0
    output = proc.output()
    assert "TRACE node_created" in output
    assert f"TRACE declared {SPECS[0].name}" in output
    assert f"TRACE publisher {PARAMS_TOPIC}" in output


@pytest.mark.parametrize("domain", ["233", "-1", "abc", "1000"])
def test_ros_domain_id_out_of_range_is_rejected(domain, node_process) -> None:
    env = ros_env(0, ROS_DOMAIN_ID=domain)  # id 0 is overwritten: never used
    proc = node_process(node_argv(), name="bad_domain", env=env)
    _assert_rejected(proc, ["ROS_DOMAIN_ID", repr(domain), "0..232"], before_init=True)


UNSHARE = shutil.which("unshare")


def _unshare_works() -> bool:
    if UNSHARE is None:
        return False
    return subprocess.run([UNSHARE, "--net", "true"], capture_output=True).returncode == 0


@pytest.mark.skipif(not _unshare_works(), reason="needs `unshare --net` (root) to run a "
                    "process with a bad discovery range safely, without a network")
@pytest.mark.parametrize("value", ["localhost", "BOGUS", "SUBNET,LOCALHOST"])
def test_bad_discovery_range_is_rejected(value, ros_domain, node_process) -> None:
    # The one test whose process lacks LOCALHOST: it runs in a network namespace of its own
    # (only a loopback that is down), so even a broken check could not reach any network.
    env = ros_env(ros_domain, ROS_AUTOMATIC_DISCOVERY_RANGE=value)
    proc = node_process([UNSHARE, "--net", *node_argv()], name="bad_range", env=env)
    _assert_rejected(proc, ["ROS_AUTOMATIC_DISCOVERY_RANGE", repr(value), "LOCALHOST"],
                     before_init=True)


# --------------------------------------------------------------------------- in-process
def test_descriptor_ranges_are_enforced_by_rclpy_after_start(ros_session) -> None:
    """The table's ranges live on in the ParameterDescriptor: rclpy refuses later sets
    (e.g. `ros2 param set`) outside them; choices and finiteness are checked too."""
    node = ros_session.create_node(NODE_NAME)
    values = declare_parameters(node, SPECS)
    assert values == {s.name: s.default for s in SPECS}
    rate = node.describe_parameter("rate_hz").floating_point_range[0]
    assert (rate.from_value, rate.to_value) == (SPEC["rate_hz"].min, SPEC["rate_hz"].max)
    count = node.describe_parameter("count").integer_range[0]
    assert (count.from_value, count.to_value) == (SPEC["count"].min, SPEC["count"].max)
    rejected = [
        Parameter("rate_hz", value=9000.0), Parameter("count", value=101),
        Parameter("mode", value="ethercat"), Parameter("rate_hz", value=math.nan),
        Parameter("enabled", value="yes"),
    ]
    for param in rejected:
        result = node.set_parameters([param])[0]
        assert not result.successful, f"{param.name}={param.value!r} was accepted"
    assert node.get_parameter("rate_hz").value == SPEC["rate_hz"].default
    assert node.set_parameters([Parameter("count", value=100)])[0].successful
    assert node.set_parameters([Parameter("mode", value="canopen")])[0].successful


RATE = SPEC["rate_hz"]


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e4, max_value=1e4),
    st.sampled_from([RATE.min, RATE.max, math.nextafter(RATE.min, 0), RATE.max * (1 + 1e-7),
                     RATE.max * (1 + 1e-5)]),
))
def test_table_check_is_never_looser_than_rclpy(rate_node, value: float) -> None:
    """Offline validation (params-file checks) accepts only what rclpy accepts at run time;
    rclpy tolerates 1e-6 relative beyond a float bound, the table does not."""
    try:
        RATE.check_value(value, "test")
        table_ok = True
    except ParameterConfigError:
        table_ok = False
    rclpy_ok = rate_node.set_parameters([Parameter("rate_hz", value=value)])[0].successful
    if table_ok:
        assert rclpy_ok, value
    if not math.isclose(value, RATE.min, rel_tol=1e-6) and not math.isclose(
        value, RATE.max, rel_tol=1e-6
    ):
        assert table_ok == rclpy_ok, value


@pytest.fixture
def rate_node(ros_session):
    node = ros_session.create_node("rate_node")
    declare_parameters(node, [RATE])
    return node


def test_topic_of_the_param_node_is_not_a_contract_topic() -> None:
    """The test node's output topic must not collide with the contract."""
    from evrr_msgs_py import topics

    assert PARAMS_TOPIC not in topics.BY_NAME
