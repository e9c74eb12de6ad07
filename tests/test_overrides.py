"""Overrides a node cannot apply are errors, never a silent default (issue 9, item 4).

rcl 9.2.8 / rclpy 7.1.6 drop or shadow a `-p` without a word: a value of another type than
the params file's (`-p driver_node:watchdog_ms:=abc` ran with the file's 5.0), a bare `-p`
behind a node section (the '/**' section loses to it), a `-p` before the --params-file that
sets it, a node-scoped `-p` for a node the process does not run. Every one of them must stop
the node executable, evrr_jump and evrr_launch with exit 2 and a message naming the node,
the parameter, the value and what it must be (or which source won), before anything starts.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.support.param_node import NODE_NAME
from tests.support.ros_processes import REPO_ROOT, VENV_BIN, NodeProcess, ros_env

CONFIG = REPO_ROOT / "config"
PLATFORM, DRIVER = CONFIG / "platform_1dof.yaml", CONFIG / "driver.yaml"


def write_params(path: Path, sections: dict[str, dict]) -> Path:
    path.write_text(yaml.safe_dump({k: {"ros__parameters": v} for k, v in sections.items()},
                                   sort_keys=False))
    return path


def param_node_argv(*ros_args: str | Path) -> list[str]:
    return [sys.executable, "-m", "tests.support.param_node", "--ros-args",
            *(str(a) for a in ros_args)]


def driver_argv(*ros_args: str | Path) -> list[str]:
    return [str(VENV_BIN / "driver_node"), "--ros-args", "--params-file", str(PLATFORM),
            "--params-file", str(DRIVER), *(str(a) for a in ros_args)]


def assert_refused(proc: NodeProcess, words: list[str], constructed: bool = False) -> str:
    """Exit 2 with an error naming every word, and the node never started its work (when
    `constructed`, the refusal comes once the process's nodes exist: before any callback, so
    nothing was commanded or enabled). The bound only catches a node that ignored the
    override and kept running."""
    try:
        code = proc.wait(60)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running: the override was ignored\n{proc.output()[-3000:]}")
    out = proc.output()
    assert code == 2, out[-3000:]
    assert "error:" in out and "Traceback" not in out, out[-3000:]
    for word in words:
        assert word in out, (word, out[-3000:])
    if constructed:
        assert "OPERATION_ENABLED" not in out, out[-3000:]
        return out
    # param_node prints its values once it runs, driver_node its loop.
    assert "PARAMS " not in out and "TRACE declared" not in out, out[-3000:]
    assert "loop running" not in out, out[-3000:]
    return out


# ------------------------------------------------------------------- rcl's typing of -p values
# Every form rcl types its own way (checked against the real rcl below): YAML 1.1 booleans
# with y/n, strtol base 0 (hex, octal), strtod (hex floats, inf/nan words, ERANGE -> string).
SAMPLES = [
    "5", "5.0", "1e3", "0x10", "010", "08", "-7", "+7", "-0", "9223372036854775807",
    "9223372036854775808", "y", "n", "yes", "No", "on", "OFF", "true", "True", "TRUE", "tRuE",
    "'5'", '"5"', "'true'", "!!str 5", "inf", "-inf", "nan", "NaN", ".inf", "-.inf", "+.inf",
    "-.Inf", "+.INF", ".nan", ".NaN", ".Nan", "+.nan", "infinity", "-Infinity", "nan(abc)",
    "1_000", "0b1", "0o17", "1.5e-3", ".5", "5.", "1e", "e3", "0x", "0xg", "0x1p3", "0x.8p1",
    "1e400", "1e-400", "1e-310", "2e308", "1e308", "abc", "~", "null", "''", "1:2",
    "[1, 2]", "[a, b]", "[true, false]", "[1.0, 2.5]", "['a', b]", "[0x10, 010]", "[-1]",
    "[]", "- 1", "5 # c",
]


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _rclpy_overrides(argv: list[str], node_name: str = "probe"):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node

    ctx = Context()
    rclpy.init(args=argv, context=ctx)
    try:
        node = Node(node_name, context=ctx, start_parameter_services=False,
                    enable_rosout=False)
        got = {k: p.value for k, p in node._parameter_overrides.items()}
        node.destroy_node()
    finally:
        ctx.try_shutdown()
    return got


def test_values_are_typed_as_rcl_types_them(ros_env) -> None:
    from evrr_msgs_py.overrides import rcl_value

    argv = ["probe", "--ros-args"]
    for i, text in enumerate(SAMPLES):
        argv += ["-p", f"v{i}:={text}"]
    applied = _rclpy_overrides(argv)
    wrong = []
    for i, text in enumerate(SAMPLES):
        ours = rcl_value(text)
        theirs = applied.get(f"v{i}")
        if ours == [] or ours is None:  # rcl leaves it unset
            ok = theirs is None
        else:
            ok = _same(ours, theirs)
        if not ok:
            wrong.append(f"{text!r}: ours {ours!r}, rcl {theirs!r}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("text", ["[1", "{a: 1}", "a: b", "[1, 'a']", "[1, [2]]"])
def test_values_rcl_cannot_apply_are_refused(text: str) -> None:
    from evrr_msgs_py.overrides import rcl_value
    from evrr_msgs_py.params import ParameterConfigError

    with pytest.raises(ParameterConfigError, match="not a ROS parameter value"):
        rcl_value(text)


# ------------------------------------------------------------- which source wins, as rclpy does
def test_the_winning_source_is_found_as_rclpy_applies_them(ros_env, tmp_path) -> None:
    """Every source writes its own value: rclpy's applied value tells which one won, and the
    analysis must name the same source (it is what a refusal message points at)."""
    from evrr_msgs_py.overrides import winning_source

    n = 0

    def val() -> str:
        nonlocal n
        n += 1
        return f"v{n}"

    def file(*keys: str) -> list[str]:
        path = write_params(tmp_path / f"f{n}.yaml", {k: {"a": val(), "b": val()} for k in keys})
        return ["--params-file", str(path)]

    def p(item: str) -> list[str]:
        return ["-p", f"{item}:={val()}"]

    cases = [
        file("/**", NODE_NAME),
        file(NODE_NAME, "/**"),
        [*file("/**"), *p("a")],
        [*file("/**", NODE_NAME), *p("a")],
        [*p("a"), *file("/**")],
        [*file("/**", NODE_NAME), *p(f"{NODE_NAME}:a")],
        [*p(f"{NODE_NAME}:a"), *p("a")],
        [*p("a"), *p(f"{NODE_NAME}:a")],
        [*file(f"/{NODE_NAME}"), *p(f"{NODE_NAME}:a"), *file(NODE_NAME)],
        [*file("/**", f"/{NODE_NAME}", NODE_NAME), *p("b"), *p("a")],
        [*file("other_node", "/*"), *p("other_node:b")],
    ]
    wrong = []
    for case in cases:
        argv = ["probe", "--ros-args", *case]
        applied = _rclpy_overrides(argv, NODE_NAME)
        for name in ("a", "b"):
            src = winning_source(argv, f"/{NODE_NAME}", name)
            # The winner's value: the file's entry in its section, or the -p text.
            if src is None:
                ours = None
            elif src.path is not None:
                ours = yaml.safe_load(src.path.read_text())[src.key]["ros__parameters"][name]
            else:
                ours = src.arg.text
            if ours != applied.get(name):
                wrong.append(f"{' '.join(case)}: {name}: ours {src}, rclpy {applied.get(name)}")
    assert not wrong, "\n".join(wrong)


# ------------------------------------------------------------------ a node executable: param_node
def test_wrong_type_over_a_params_file_is_refused(node_process, tmp_path) -> None:
    # rcl keeps the file's int next to the -p string and rclpy reads the int: it ran with 3.
    f = write_params(tmp_path / "p.yaml", {NODE_NAME: {"count": 3}})
    proc = node_process(param_node_argv("--params-file", f, "-p", f"{NODE_NAME}:count:=abc"))
    assert_refused(proc, [f"node '/{NODE_NAME}'", f"-p {NODE_NAME}:count:=abc",
                          "parameter 'count' must be int ([0, 100]), got str 'abc'"])


def test_bare_p_behind_the_node_section_is_refused_naming_the_file(node_process,
                                                                   tmp_path) -> None:
    f = write_params(tmp_path / "p.yaml", {"/**": {"b": "wild"}, NODE_NAME: {"a": "node"}})
    proc = node_process(param_node_argv("--params-file", f, "-p", "a:=cli"))
    assert_refused(proc, [f"node '/{NODE_NAME}'",
                          f"-p a:=cli is overridden by a = 'node' from the '{NODE_NAME}' "
                          f"section of {f}", "a bare -p sets the '/**' section",
                          f"use -p {NODE_NAME}:a:=cli"])


def test_p_before_the_params_file_that_sets_it_is_refused(node_process, tmp_path) -> None:
    f = write_params(tmp_path / "p.yaml", {"/**": {"b": "wild"}})
    proc = node_process(param_node_argv("-p", "b:=cli", "--params-file", f))
    assert_refused(proc, [f"-p b:=cli is overridden by b = 'wild' from the '/**' section of "
                          f"{f}, given after it", "put the -p after the --params-file"])


def test_bare_p_behind_a_node_scoped_p_is_refused(node_process, tmp_path) -> None:
    # The file puts '/**' first, so the node's section (of the first -p) applies after it.
    f = write_params(tmp_path / "p.yaml", {"/**": {"b": "wild"}})
    proc = node_process(param_node_argv("--params-file", f, "-p", f"{NODE_NAME}:a:=one",
                                        "-p", "a:=two"))
    assert_refused(proc, [f"-p a:=two is overridden by a = 'one' from -p {NODE_NAME}:a:=one",
                          "the node's own section beats", f"use -p {NODE_NAME}:a:=two"])


def test_a_p_that_did_not_take_effect_is_refused(node_process, tmp_path) -> None:
    # The file's (wrong) int shadows the -p string in rcl; the -p itself is right.
    f = write_params(tmp_path / "p.yaml", {NODE_NAME: {"c": 5}})
    proc = node_process(param_node_argv("--params-file", f, "-p", f"{NODE_NAME}:c:=cli"))
    assert_refused(proc, [f"-p {NODE_NAME}:c:=cli did not take effect: the node got c = 5"])


def test_unknown_parameter_names_the_node_and_what_it_knows(node_process) -> None:
    proc = node_process(param_node_argv("-p", f"{NODE_NAME}:rate:=5.0"))
    assert_refused(proc, [f"unknown parameter 'rate' of node '/{NODE_NAME}'",
                          "did you mean 'rate_hz'?", "known: rate_hz, count, mode, enabled"])


def test_p_for_a_node_the_process_does_not_run_is_refused(node_process) -> None:
    proc = node_process(param_node_argv("-p", "param_nod:a:=x"))
    assert_refused(proc, ["-p param_nod:a:=x names node 'param_nod', which this process "
                          f"does not run (its nodes: /{NODE_NAME})"], constructed=True)


def test_builtin_parameter_of_the_wrong_type_is_refused(node_process) -> None:
    # rclpy raised InvalidParameterTypeException from Node() (a traceback, exit 1).
    proc = node_process(param_node_argv("-p", "use_sim_time:=abc"))
    assert_refused(proc, ["-p use_sim_time:=abc", "parameter 'use_sim_time' must be bool, "
                          "got str 'abc'"])


# ------------------------------------------------------------------ the real driver_node
def test_driver_node_wrong_type_with_params_files(node_process) -> None:
    proc = node_process(driver_argv("-p", "driver_node:watchdog_ms:=abc"))
    assert_refused(proc, ["node '/driver_node'", "-p driver_node:watchdog_ms:=abc",
                          "parameter 'watchdog_ms' must be float ([1, 100] ms), got str 'abc'"])


def test_driver_node_bare_p_loses_to_driver_yaml(node_process) -> None:
    proc = node_process(driver_argv("-p", "watchdog_ms:=20"))
    assert_refused(proc, ["-p watchdog_ms:=20 is overridden by watchdog_ms = 5.0 from the "
                          f"'driver_node' section of {DRIVER}",
                          "use -p driver_node:watchdog_ms:=20"])


@pytest.mark.parametrize(("item", "words"), [
    # the executor too is read from the declared parameter: rcl refuses the -p itself
    ("executor:=[1", ["ROS initialisation failed", "-p executor:=[1"]),
    ("driver_node:watchdog_ms:=[1", ["ROS initialisation failed",
                                      "-p driver_node:watchdog_ms:=[1"]),
])
def test_driver_node_unparsable_p_exits_2(item, words, node_process) -> None:
    assert_refused(node_process(driver_argv("-p", item)), words)


def test_driver_node_refuses_a_p_for_the_controller(node_process) -> None:
    proc = node_process(driver_argv("-p", "jump_controller:q2_0:=-2.0"))
    assert_refused(proc, ["-p jump_controller:q2_0:=-2.0 names node 'jump_controller', "
                          "which this process does not run (its nodes: /driver_node)"],
                   constructed=True)


# ------------------------------------------------------------------ evrr_jump / evrr_launch
def test_set_values_are_checked_against_the_node_tables() -> None:
    from evrr_drivers.bringup import jump_pipeline
    from evrr_msgs_py.params import ParameterConfigError

    bad = [
        ({"jump_controller": {"q2_0": "abc"}},
         "node 'jump_controller': --set jump_controller:q2_0=abc: parameter 'q2_0' must be "
         "float ([-3.14159, 0] rad), got str 'abc'"),
        ({"jump_controller": {"q2_00": "-2.0"}},
         "--set jump_controller:q2_00=-2.0: unknown parameter 'q2_00' of node "
         "'jump_controller' (did you mean 'q2_0'?); known: "),
        ({"driver_node": {"watchdog_ms": "0.5"}}, "parameter 'watchdog_ms' = 0.5 is outside"),
        ({"monitor": {"bag_dir": "123"}}, "parameter 'bag_dir' must be str"),  # rcl: an int
        ({"driver_node": {"cpu_affinity": "[1"}}, "not a ROS parameter value"),
    ]
    for extra, needle in bad:
        with pytest.raises(ParameterConfigError) as info:
            jump_pipeline(extra=extra)
        assert needle in str(info.value), (extra, str(info.value))
    # rcl's forms are accepted as rcl reads them: 1e1 is a float, 20 an int for a float.
    jump_pipeline(extra={"driver_node": {"watchdog_ms": "1e1", "iq_limit_a": "20",
                                         "canopen.emulate": "true", "cpu_affinity": "[]"},
                         "monitor": {"bag_dir": "'123'", "use_sim_time": "false"}})


def _run(argv: list[str], ros_domain: int, timeout: float = 120.0) -> subprocess.CompletedProcess:
    # The bound only stops a run that ignored the override (it ran a whole jump before).
    return subprocess.run([str(VENV_BIN / argv[0]), *argv[1:]], cwd=REPO_ROOT,
                          env=ros_env(ros_domain, EVRR_EXIT_WITH_PARENT="1"),
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(("override", "said"), [
    ("jump_controller:q2_0=abc", "node 'jump_controller': --set jump_controller:q2_0=abc: "
     "parameter 'q2_0' must be float ([-3.14159, 0] rad), got str 'abc'"),
    ("jump_controller:q2_00=-2.0", "unknown parameter 'q2_00' of node 'jump_controller' (did "
     "you mean 'q2_0'?); known: "),
], ids=["wrong_type", "unknown"])
def test_evrr_jump_bad_set_exits_2_before_anything_starts(override, said, tmp_path,
                                                          ros_domain) -> None:
    run = tmp_path / "run"
    proc = _run(["evrr_jump", "--set", override, "--out-dir", str(run), "--no-plot"],
                ros_domain)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert said in proc.stderr, out[-3000:]
    assert "starting pipeline" not in out and not run.exists(), out[-3000:]


def test_evrr_launch_wrong_type_set_exits_2_before_anything_starts(tmp_path,
                                                                   ros_domain) -> None:
    logs = tmp_path / "logs"
    try:
        proc = _run(["evrr_launch", "--set", "driver_node:watchdog_ms=abc", "--log-dir",
                     str(logs), "--bag-dir", str(tmp_path / "bag")], ros_domain, timeout=60.0)
    except subprocess.TimeoutExpired:
        pytest.fail("evrr_launch kept running with the override ignored")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-3000:]
    assert ("node 'driver_node': --set driver_node:watchdog_ms=abc: parameter 'watchdog_ms' "
            "must be float ([1, 100] ms), got str 'abc'") in proc.stderr, out[-3000:]
    assert not logs.exists(), out[-3000:]
