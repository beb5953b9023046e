"""Smoke tests of the benchmark suite on tiny sizes: each measure runs and returns its keys."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from benchmarks import run as suite
from benchmarks.loop_fps import measure_loop_fps
from benchmarks.sample_efficiency import RECIPE_CANDIDATES, RECIPE_COMPONENTS, commands, experiments, main as se_main, summarise_run
from benchmarks.scaling import measure_memory, measure_num_envs_fps, rss_bytes

# 600 frames: past the 500-step option cap, so the option replay holds finished options
WARMUP = 600


def test_loop_fps_runs_both_loops_at_the_same_update_ratio():
    out = measure_loop_fps(round_frames=64, rounds=1, learning_starts=32, warmup_frames=WARMUP)
    for key in ("loop_fps_ratio_daqn_over_dqn", "loop_fps_ratio_daqn_over_dqn_wall", "daqn_fps_cpu",
                "dqn_fps_cpu", "daqn_fps_wall", "dqn_fps_wall", "timed_updates", "target"):
        assert key in out
    assert out["daqn_fps_cpu"] > 0 and out["dqn_fps_cpu"] > 0
    assert out["loop_fps_ratio_daqn_over_dqn"] == pytest.approx(out["daqn_fps_cpu"] / out["dqn_fps_cpu"], rel=0.01)
    # one update per 4 frames in both loops once warm: 64 timed frames -> 16 updates each
    assert out["timed_updates"] == {"dqn": 16, "daqn": 16}
    assert out["timed_frames_per_loop"] == 64


def test_recipe_fps_times_both_presets_at_the_same_update_ratio():
    from benchmarks.recipe_fps import measure_recipe_fps

    small = ("agent.learner.learning_starts=32", "agent.replay.capacity=4000", "agent.network.head_capacity=20")
    out = measure_recipe_fps(round_frames=64, rounds=1, common=small)
    assert out["fps_ratio_daqn_over_paper"] == pytest.approx(out["daqn_fps_cpu"] / out["daqn_paper_fps_cpu"], rel=0.01)
    assert out["timed_updates"] == {"daqn_paper": 16, "daqn": 16}


def test_loop_fps_rejects_bad_sizes():
    with pytest.raises(ValueError, match="round_frames"):
        measure_loop_fps(round_frames=4, rounds=1)


def test_memory_reports_a_full_replay_and_planner_tables():
    out = measure_memory(frames=WARMUP, capacity=256, learning_starts=32)
    assert out["frames"] >= WARMUP
    assert out["replay"] == {**out["replay"], "capacity": 256, "stored": 256, "full": True}
    assert out["replay"]["bytes"] > 0
    assert out["rss_mb"] > 0 and out["peak_rss_mb"] >= out["rss_mb"]
    assert out["planner"]["states"] >= 1
    assert out["updates"] > 0


def test_num_envs_reports_each_config_as_rate_or_error():
    out = measure_num_envs_fps(round_frames=32, rounds=1, learning_starts=32, warmup_frames=32, parallel=False)
    assert out["fps"]["num_envs_1"] > 0
    assert set(out["fps"]) | set(out["errors"]) == {"num_envs_1", "num_envs_2_serial"}
    for name in out["fps"]:
        if name != "num_envs_1":
            assert out["ratio_over_num_envs_1"][name] > 0


def test_rss_is_positive():
    mem = rss_bytes()
    assert mem["rss"] > 0 and mem["peak_rss"] >= mem["rss"]


def test_suite_merges_sections_and_records_failures():
    sizes = {"replay": {"num": 600, "chunk": 100}, "density": {"frames": 50}}
    out = suite.run_suite(sections=["replay", "density"], sizes=sizes)
    assert out["errors"] == {}
    assert 0 < out["replay_bytes_per_transition"] < 56_448
    assert out["replay_ratio_over_naive"] == pytest.approx(out["replay_bytes_per_transition"] / 56_448, rel=1e-3)
    assert out["density_update_us"] > 0 and out["density_over_raw_ale_frame"] > 0
    assert out["machine"]["nproc"] >= 1 and "date_utc" in out
    broken = suite.run_suite(sections=["density"], sizes={"density": {"frames": 1}})
    assert "frames must be >= 5" in broken["errors"]["density"]
    with pytest.raises(ValueError, match="unknown sections"):
        suite.run_suite(sections=["nope"])
    json.dumps(out)  # the CLI prints this object as one line


def test_sample_efficiency_commands_carry_the_overrides():
    exp = experiments()
    cmds = commands(exp["toy_mr_original"], "0,1,2", Path("/tmp/se"))
    assert len(cmds) == 5
    joined = [" ".join(c) for c in cmds]
    assert all("env.map_file=" in j and "full_mr_map.txt" in j and "env.sector_file=" in j
               and "full_mr_map_abs.txt" in j and "seed=0,1,2" in j and "env.lives=1" in j
               and "eval=original" in j and "eval.every_frames" not in j for j in joined)
    assert any("agent.l0=oracle" in j for j in joined)
    assert {c[c.index("-m") + 1 + len(exp["toy_mr_original"].env_overrides)] for c in cmds} == {
        "agent=daqn", "agent=daqn_paper", "agent=ddqn", "agent=im"}
    # the ablation: the full recipe, then each component left out once
    ablation = {c[c.index("agent=daqn") + 1]: {a for a in c if a.startswith("agent.") and "name=" not in a}
                for c in commands(exp["ablation"], "0,1", Path("/tmp/se"))}
    assert ablation.pop("agent.name=daqn_full") == set()  # agent=daqn itself
    assert len(ablation) == len(RECIPE_COMPONENTS) and all(len(parts) == 1 for parts in ablation.values())
    assert {next(iter(p)) for p in ablation.values()} == set(RECIPE_COMPONENTS.values())
    # the candidates: the recipe plus each proposed change once, on the ablation's map and budget
    candidates = commands(exp["candidates"], "0,1", Path("/tmp/se"))
    assert [c[c.index("agent=daqn") + 2] for c in candidates] == list(RECIPE_CANDIDATES.values())
    assert (exp["candidates"].env_overrides, exp["candidates"].frames) == (exp["ablation"].env_overrides,
                                                                           exp["ablation"].frames)
    # leaving a component out restores the paper's setting: the schema's default (agent=daqn_paper's)
    import yaml
    from omegaconf import OmegaConf

    from daqn.config import DAQNAgentConfig

    paper = OmegaConf.structured(DAQNAgentConfig)
    for override in RECIPE_COMPONENTS.values():
        key, value = override.split("=")
        assert OmegaConf.select(paper, key.removeprefix("agent.")) == yaml.safe_load(value), override
    four = commands(exp["four_rooms"], "0", Path("/tmp/se"))
    assert all("total_frames=500000" in c and "env=four_rooms" in c for c in four)
    assert [c for c in four if "agent=ddqn" in c] and [c for c in four if "agent=im" in c]
    with pytest.raises(ValueError, match="seeds"):
        commands(exp["four_rooms"], "0,x", Path("/tmp/se"))
    assert se_main(["four_rooms", "--dry-run", "--root", "/tmp/se"]) == 0


def test_sample_efficiency_can_pick_agents_and_stop_when_solved():
    exp = experiments()["four_rooms"]
    only = commands(exp, "0", Path("/tmp/se"), stop_at=1.0, agents=["daqn"], eval_every=1000)
    assert len(only) == 1 and "agent=daqn" in only[0] and "stop_at_eval_reward=1.0" in only[0]
    assert "eval=quick" in only[0] and "eval.every_frames=1000" in only[0] and "resume=true" not in only[0]
    assert "resume=true" in commands(exp, "0", Path("/tmp/se"), agents=["daqn"], resume=True)[0]
    assert not any(a.startswith("stop_at") for c in commands(exp, "0", Path("/tmp/se")) for a in c)
    with pytest.raises(ValueError, match="unknown agents"):
        commands(exp, "0", Path("/tmp/se"), agents=["daqn_oracle"])  # Four Rooms runs no oracle
    with pytest.raises(SystemExit):
        se_main(["four_rooms", "--agents", "dqn", "--dry-run"])


def test_collect_copies_each_runs_metrics_into_the_data_layout(tmp_path):
    from benchmarks.sample_efficiency import collect

    exp = experiments()["four_rooms"]
    for seed in (0, 1):
        run = tmp_path / "runs" / "four_rooms" / "ddqn" / f"{seed}-four_rooms-ddqn-seed{seed}"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text(f"frames,eval_reward\n1000,{seed}\n")
        (run / "run_info.json").write_text(json.dumps({"agent": "ddqn", "seed": seed, "env": "four_rooms"}))
    copied = collect(exp, tmp_path / "runs", tmp_path / "data")
    assert [p.relative_to(tmp_path / "data").as_posix() for p in copied] == [
        "four_rooms/ddqn/seed0/metrics.csv", "four_rooms/ddqn/seed1/metrics.csv"]
    assert (tmp_path / "data/four_rooms/ddqn/seed1/metrics.csv").read_text().endswith("1000,1\n")


def test_summarise_run_finds_the_first_solving_frame(tmp_path):
    csv_path = tmp_path / "metrics.csv"
    csv_path.write_text("frames,eval_reward,rooms_discovered\n1000,,1\n2000,0.0,2\n3000,1.0,4\n4000,0.5,3\n")
    out = summarise_run(csv_path)
    assert out["frames_to_solve"] == 3000
    assert out["best_eval_reward"] == 1.0 and out["final_eval_reward"] == 0.5
    assert out["max_rooms_discovered"] == 4 and out["frames"] == 4000
    assert out["rooms_first_at"] == {1: 1000, 2: 2000, 4: 3000}
    assert out["eval_rewards"] == {2000: 0.0, 3000: 1.0, 4000: 0.5}
    assert "frames_to_solve_greedy" not in out  # a run without eval.greedy
    assert out["first_eval_at_0_95"] == 3000 and out["dips_below_0_9_after"] == [4000]
    csv_path.write_text("frames,eval_reward\n1000,0.5\n2000,0.9\n")
    out = summarise_run(csv_path)
    assert out["first_eval_at_0_95"] is None and out["dips_below_0_9_after"] is None  # never steady-eligible


def test_summarise_run_reads_the_greedy_evaluation_when_logged(tmp_path):
    csv_path = tmp_path / "metrics.csv"
    csv_path.write_text("frames,eval_reward,eval_reward_greedy\n1000,0.5,0.0\n1500,,\n2000,0.8,1.0\n3000,0.9,1.0\n")
    out = summarise_run(csv_path)
    assert out["frames_to_solve"] is None and out["frames_to_solve_greedy"] == 2000
    assert out["eval_rewards_greedy"] == {1000: 0.0, 2000: 1.0, 3000: 1.0}


def test_optimizer_step_benchmark_reports_every_setting_against_the_old_one():
    from benchmarks.optimizer_step import SETTINGS, measure, synthetic_state

    state = synthetic_state()
    bits = state[2][2].view(torch.int32)  # first trunk layer: mostly zero, a fifth subnormal
    assert 0.7 < float((bits == 0).float().mean()) < 0.8  # read as bits: a flushing thread reads
    assert 0.1 < float(((bits > 0) & (bits < 0x00800000)).float().mean()) < 0.3  # subnormals as 0
    out = measure(state, steps=2, rounds=1)
    assert set(out["ms_per_step"]) == {f"{k}_flush_{f}" for k, f in SETTINGS}
    assert out["ratio_over_per_tensor_unflushed"]["per_tensor_flush_False"] == 1.0
    assert all(v > 0 for v in out["ms_per_step"].values())


def test_replan_section_times_both_explore_scopes():
    from benchmarks.replan import build_planner

    assert build_planner(100, explore_scope="local").strategies.budgets.shared
    assert not build_planner(100).strategies.budgets.shared
    out = suite.run_suite(sections=["replan"], sizes={"replan": {"updates": 5}})
    assert out["errors"] == {}
    assert set(out["replan_ms"]) == {"100", "1000", "5000"} and set(out["replan_ms_local"]) == {"100", "1000"}
    for k, v in out["replan_ms_local"].items():
        assert v > 0 and out["replan_local_over_state"][k] == pytest.approx(v / out["replan_ms"][k], abs=0.01)


def test_l1_testbed_runs_the_preset_planner_deterministically():
    from benchmarks.l1_testbed import run

    a = run(0, 3000, overrides=["planner.n_explore=5"])
    assert 3000 <= a["frames"] < 3000 + 500 and a["rooms"] >= 2 and a["explore_runs"] > 0 and a["all_rooms_at"] is None
    assert a["frames_to_rooms"][2] <= 3000
    b = run(0, 3000, overrides=["planner.n_explore=5"])
    assert {k: v for k, v in b.items() if k != "fps"} == {k: v for k, v in a.items() if k != "fps"}
    assert run(0, 3000)["explore_runs"] != a["explore_runs"]  # the override reached the planner
    assert 0 < a["explore_frames"] <= a["frames"] and len(a["rooms_missing"]) > 0
    assert [int(r) for r in a["frames_to_rooms"]] == list(range(1, a["rooms"] + 1))
    # noisy skills: the oracle's random actions change the option runs, so the explore runs too
    noisy = run(0, 3000, overrides=["planner.n_explore=5"], skill_epsilon=0.5)
    assert noisy["skill_epsilon"] == 0.5 and noisy["explore_frames"] != a["explore_frames"]
    # evaluations (own env, own RNG, the planner restored after each) leave the run as it was
    c = run(0, 3000, overrides=["planner.n_explore=5"], eval_every=1000, eval_frames=300)
    assert list(c["evals"]) == [1000, 2000, 3000] and all(0.0 <= r <= 1.0 for r in c["evals"].values())
    assert {k: c[k] for k in a if k != "fps"} == {k: v for k, v in a.items() if k != "fps"}
