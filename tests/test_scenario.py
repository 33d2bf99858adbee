import dataclasses

import pytest

from chaoslink import ScenarioError, builtin_names, load, loads, with_overrides

MINIMAL = """
version = 1
name = "tiny"
duration = 10.0
[agents]
positions = [[0, 0], [3, 4]]
"""


def test_builtins_are_listed_and_load():
    assert {"five-robots", "static-five"} <= set(builtin_names())
    sc = load("five-robots")
    assert sc.n_agents == 5 and sc.motion is not None and len(sc.obstacles) == 1
    assert sc.estimator.nu == 0.5 and sc.channel.tau == 2.0


def test_a_minimal_file_gets_the_defaults(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(MINIMAL)
    sc = load(path)
    assert sc.name == "tiny" and sc.motion is None and sc.oscillator.name == "rossler"


def test_unknown_name_suggests_and_lists():
    with pytest.raises(ScenarioError) as err:
        load("five-robot")
    text = str(err.value)
    assert "'five-robots'" in text and "static-five" in text


@pytest.mark.parametrize("top, tables, key, fix", [
    ("", "", "version", "version = 1"),
    ("version = 1", "[channel]\ntau = -2", "channel.tau", "tau = 2"),
    ("version = 1", "[channel]\ntua = 2", "channel.tua", "did you mean 'tau'"),
    ("version = 1\ndt = 'fast'", "", "dt", "a number"),
    ("version = 1\nrecord_interval = 0.015", "", "record_interval", "multiple of dt"),
    ("version = 1", "[estimator]\nnu = 0", "estimator.nu", "nu = 0.5"),
    ("version = 1", "[oscillator]\nkind = 'chua'", "oscillator.kind", "rossler"),
    ("version = 2", "", "version", "version = 1"),
])
def test_bad_files_name_the_file_the_key_and_the_fix(tmp_path, top, tables, key, fix):
    body = MINIMAL.replace("version = 1\n", "")
    head, agents = body.split("[agents]")
    path = tmp_path / "bad.toml"
    path.write_text(f"{top}\n{head}\n{tables}\n[agents]{agents}")
    with pytest.raises(ScenarioError) as err:
        load(path)
    text = str(err.value)
    assert str(path) in text and key in text and fix in text


def test_agent_arrays_must_match():
    text = MINIMAL + "offsets = [[0, 0]]\n"
    with pytest.raises(ScenarioError, match="agents.offsets"):
        loads(text, source="x.toml")


def test_syntax_errors_are_scenario_errors():
    with pytest.raises(ScenarioError, match="not valid TOML"):
        loads("version = = 1", source="broken.toml")


def test_overrides_are_validated_again():
    sc = load("static-five")
    assert with_overrides(sc, exchange_period=0.05).coupling == "sampled"
    assert with_overrides(sc, seed=4).seed == 4
    with pytest.raises(ScenarioError, match="exchange_period"):
        with_overrides(sc, exchange_period=0.015)
    with pytest.raises(ScenarioError, match="dt"):
        with_overrides(sc, dt=0.5)
    with pytest.raises(ScenarioError, match="seed"):
        dataclasses.replace(sc, seed=-1)
