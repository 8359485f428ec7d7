"""The bridge's command line and TOML settings."""

import pytest

from hdsac_metadrive.cli import parse_scenarios, parser, settings_from


def settings(argv):
    return settings_from(parser().parse_args(argv))


def test_scenario_sets():
    assert parse_scenarios("train") == (100, 20)
    assert parse_scenarios("test") == (1000, 50)
    assert parse_scenarios("5..7") == (5, 3)
    for bad in ["7..5", "x", "1..y", "-1..3"]:
        with pytest.raises(ValueError):
            parse_scenarios(bad)


def test_options_override_the_toml_file(tmp_path):
    cfg = tmp_path / "bridge.toml"
    cfg.write_text(
        'vehicle_id = "md-7"\nconnect = ["tcp/127.0.0.1:7447"]\nscenarios = "test"\nhorizon = 1500\n'
        "free_level = 0.9\n[env]\naccident_prob = 0.5\n"
    )
    s = settings(["--config", str(cfg), "--horizon", "2000", "--no-learner-pacing"])
    assert (s.vehicle_id, s.connect, s.first_seed, s.num_scenarios) == ("md-7", ["tcp/127.0.0.1:7447"], 1000, 50)
    assert (s.horizon, s.free_level, s.learner_slack_steps, s.env) == (2000, 0.9, None, {"accident_prob": 0.5})
    s = settings(["--listen", "tcp/127.0.0.1:0", "--scenarios", "1..2", "--human", "input"])
    assert (s.first_seed, s.num_scenarios, s.human, s.learner_slack_steps) == (1, 2, "input", 10)


def test_bad_settings_are_clear_errors(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('connect = ["tcp/127.0.0.1:1"]\nhorizn = 10\n')
    with pytest.raises(ValueError, match="unknown keys horizn"):
        settings(["--config", str(cfg)])
    with pytest.raises(ValueError, match="no network"):
        settings([])
    with pytest.raises(SystemExit):
        parser().parse_args(["--human", "robot"])
    assert "invalid choice" in capsys.readouterr().err


def test_onboard_actor_options():
    s = settings(["--listen", "tcp/127.0.0.1:0", "--actor", "onboard", "--policy", "p.safetensors",
                  "--deterministic", "--no-wait-for-learner"])
    assert (s.actor, s.policy, s.deterministic, s.wait_for_learner) == ("onboard", "p.safetensors", True, False)
    assert not s.waits_for_learner()
    s = settings(["--listen", "tcp/127.0.0.1:0", "--actor", "onboard", "--policy", "p.safetensors"])
    assert (s.deterministic, s.waits_for_learner()) == (False, True)
    s = settings(["--listen", "tcp/127.0.0.1:0"])
    assert (s.actor, s.waits_for_learner()) == ("remote", False)
    with pytest.raises(SystemExit):
        parser().parse_args(["--actor", "cloud"])


def test_a_bad_policy_file_is_a_clear_error(tmp_path, caplog, fds_bytes):
    from hdsac_metadrive.cli import main

    bad = tmp_path / "p.safetensors"
    bad.write_bytes(b"not a policy")
    fds = tmp_path / "fds.bin"
    fds.write_bytes(fds_bytes)
    rc = main(["--listen", "tcp/127.0.0.1:0", "--actor", "onboard", "--policy", str(bad),
               "--descriptor-set", str(fds)])
    assert rc == 2
    assert "p.safetensors" in caplog.text
