"""daqn-plot: run discovery, run naming, seed alignment and the drawn figure."""
import json

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from daqn.logging import RunLogger
from daqn.plot import aggregate, find_metrics_files, main, plot_runs, read_run_identity

COLUMNS = ("frames", "fps", "eval_reward", "rooms_discovered")


def write_run(run_dir, agent, seed, env, eval_offset, frames_max=10_000, hydra=False):
    """A real metrics.csv (via RunLogger): eval every 2nd row, eval_reward = frames/1000 + offset."""
    with RunLogger(run_dir, columns=COLUMNS) as logger:
        for i, frames in enumerate(range(1000, frames_max + 1, 1000)):
            row = {"fps": 500.0, "rooms_discovered": min(i, 5) + seed}
            if i % 2 == 1:
                row["eval_reward"] = frames / 1000 + eval_offset
            logger.log_scalars(frames, row)
    if hydra == "agent.name":  # the agent config names itself
        (run_dir / ".hydra").mkdir()
        (run_dir / ".hydra" / "config.yaml").write_text(
            f"seed: {seed}\nagent:\n  name: {agent}\nenv:\n  name: {env}\n")
    elif hydra:  # only Hydra's record of the chosen agent group option
        (run_dir / ".hydra").mkdir()
        (run_dir / ".hydra" / "config.yaml").write_text(
            f"seed: {seed}\nagent:\n  lr: 0.001\nenv:\n  name: {env}\n")
        (run_dir / ".hydra" / "hydra.yaml").write_text(
            f"hydra:\n  runtime:\n    choices:\n      agent: {agent}\n      env: {env}\n")
    else:
        (run_dir / "run_info.json").write_text(json.dumps({"agent": agent, "seed": seed, "env": env}))


@pytest.fixture
def multirun(tmp_path):
    root = tmp_path / "multirun" / "2026-12-14" / "12-00-00"
    jobs = [("daqn", 0, 0.0), ("daqn", 1, 2.0), ("ddqn", 0, -5.0), ("ddqn", 1, -5.0)]
    for job, (agent, seed, offset) in enumerate(jobs):
        write_run(root / str(job), agent, seed, "toy_mr", offset, hydra={2: "agent.name", 3: "choice"}.get(job, False))
    return tmp_path / "multirun"


def test_finds_every_metrics_csv_and_names_runs(multirun):
    files = find_metrics_files([multirun])
    assert len(files) == 4
    identities = sorted(read_run_identity(f.parent) for f in files)
    assert identities == [("daqn", 0, "toy_mr"), ("daqn", 1, "toy_mr"), ("ddqn", 0, "toy_mr"), ("ddqn", 1, "toy_mr")]


def test_dir_name_is_the_fallback_identity(tmp_path):
    write_run(tmp_path / "my_run", "x", 0, "e", 0.0)
    (tmp_path / "my_run" / "run_info.json").unlink()
    assert read_run_identity(tmp_path / "my_run") == ("my_run", None, None)


def test_aggregate_aligns_seeds_on_a_common_grid():
    x1, y1 = np.array([0.0, 10.0]), np.array([0.0, 10.0])
    x2, y2 = np.array([0.0, 5.0, np.nan]), np.array([2.0, 7.0, 1.0])  # shorter seed, NaN row
    grid, mean, low, high, std, count = aggregate([x1, x2], [y1, y2], grid_points=11, common_range=False)
    assert np.allclose(grid, np.arange(11))
    assert np.allclose(mean[:6], np.arange(6) + 1.0)  # both seeds: (x + x+2) / 2
    assert np.allclose(mean[6:], np.arange(6, 11))  # only the long seed
    assert np.allclose(low[:6], np.arange(6)) and np.allclose(high[:6], np.arange(6) + 2)
    assert np.allclose(std[:6], 1.0)
    assert count.tolist() == [2] * 6 + [1] * 5
    grid, mean, *_, count = aggregate([x1, x2], [y1, y2], grid_points=6)  # default: range of all seeds
    assert np.allclose(grid, np.arange(6)) and np.allclose(mean, np.arange(6) + 1.0)
    assert count.tolist() == [2] * 6


def test_hold_last_keeps_a_run_stopped_early_at_its_final_value():
    solved_early = (np.array([0.0, 4.0]), np.array([0.0, 1.0]))  # stopped once solved
    solved_late = (np.array([0.0, 10.0]), np.array([0.0, 1.0]))
    xs, ys = zip(solved_early, solved_late)
    grid, mean, *_, count = aggregate(xs, ys, grid_points=11, hold_last=True)
    assert np.allclose(grid, np.arange(11)) and count.tolist() == [2] * 11
    assert np.allclose(mean[4:], (1.0 + np.arange(4, 11) / 10) / 2)  # the early run stays at 1
    assert mean[-1] == 1.0
    _, dropped, *_ = aggregate(xs, ys, grid_points=11, common_range=False)
    assert np.allclose(dropped[5:], np.arange(5, 11) / 10)  # without it the mean falls where it stopped


def test_plot_runs_draws_both_agents_with_mean_and_spread(multirun):
    fig = plot_runs([multirun], spread="minmax", grid_points=50)
    eval_ax, rooms_ax = fig.axes[:2]
    assert "Evaluation reward" in eval_ax.get_title() and "Rooms discovered" in rooms_ax.get_title()
    labels = {line.get_label(): line for line in eval_ax.get_lines()}
    assert set(labels) == {"daqn (n=2)", "ddqn (n=2)"}
    # eval rows are at 2000, 4000, ..., 10000; daqn mean = frames/1000 + 1 (offsets 0 and 2)
    x, y = labels["daqn (n=2)"].get_data()
    assert x[0] == 2000 and x[-1] == 10_000
    assert np.allclose(y, x / 1000 + 1.0)
    assert np.allclose(labels["ddqn (n=2)"].get_data()[1], x / 1000 - 5.0)
    bands = [c for c in eval_ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 2
    # the daqn band spans min..max = mean -+ 1
    band_y = bands[0].get_paths()[0].vertices[:, 1]
    assert np.isclose(band_y.max() - band_y.min(), (10 + 2) - 2)
    assert {line.get_label() for line in rooms_ax.get_lines()} == {"daqn (n=2)", "ddqn (n=2)"}


def test_cli_writes_a_png(multirun, tmp_path, capsys):
    out = tmp_path / "figs" / "fig.png"
    assert main([str(multirun), "--out", str(out), "--spread", "std"]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert str(out) in capsys.readouterr().out


def test_one_row_of_panels_per_env(multirun, tmp_path):
    write_run(tmp_path / "four_rooms_run", "daqn", 0, "four_rooms", 0.0)
    fig = plot_runs([multirun, tmp_path / "four_rooms_run"])
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["four_rooms: Evaluation reward", "four_rooms: Rooms discovered",
                      "toy_mr: Evaluation reward", "toy_mr: Rooms discovered"]
    assert [line.get_label() for line in fig.axes[0].get_lines()] == ["daqn"]


def test_clear_error_when_no_metrics(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty"):
        plot_runs([tmp_path / "empty"])
    assert main([str(tmp_path / "empty"), "--out", str(tmp_path / "f.png")]) == 2
    assert "no metrics.csv found" in capsys.readouterr().err
    assert not (tmp_path / "f.png").exists()


HEADER = "frames,fps,eval_reward,rooms_discovered\n"


def write_csv(run_dir, text):
    """A metrics.csv written as given (the corrupt cases the logger never writes)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "metrics.csv"
    path.write_text(text)
    return path


def read(path, capsys):
    from daqn.plot import read_metrics

    columns = read_metrics(path)
    return columns, capsys.readouterr().err


def test_clean_file_with_empty_cells_reads_without_a_word(tmp_path, capsys):
    write_run(tmp_path / "run", "daqn", 0, "toy_mr", 0.0)  # eval_reward empty every other row
    columns, err = read(tmp_path / "run" / "metrics.csv", capsys)
    assert err == ""
    assert columns["frames"].tolist() == list(range(1000, 10_001, 1000))
    assert np.isnan(columns["eval_reward"][0]) and columns["eval_reward"][1] == 2.0


@pytest.mark.parametrize(
    "body, kept_frames, warning",
    [
        ("1000,1,,0\n3000,1,,0\n2000,1,,0\n4000,1,,0\n", [1000, 3000, 4000],
         "line 4: frames 2000 is below frames 3000 of line 3: row dropped"),
        ("1000,1,,0\n2000,1,,0\n2000,1,5,0\n3000,1,,0\n", [1000, 2000, 3000],
         "line 4: frames 2000 repeats frames 2000 of line 3: row dropped"),
        ("1000,1,,0\nabc,1,,0\n3000,1,,0\n", [1000, 3000], "line 3: frames cell 'abc' is not a number: row dropped"),
        ("1000,1,,0\n,1,,0\n3000,1,,0\n", [1000, 3000], "line 3: frames cell is empty: row dropped"),
        ("1000,1,,0\nnan,1,,0\n3000,1,,0\n", [1000, 3000], "line 3: frames cell 'nan' is not finite: row dropped"),
        ("1000,1,,0\n2000,1,0\n3000,1,,0,7\n4000,1,,0\n", [1000, 4000],
         "line 3: 3 cells, the header has 4: row dropped"),
        ("1000,1,,0\n2000,1,,0\n3000,1,,", [1000, 2000],
         "line 4: last line has no newline (a run killed mid-write?): row dropped"),
        ("1000,1,,0\n" + "\0" * 64, [1000],  # a tail of zeros after a power loss
         "line 3: last line has no newline (a run killed mid-write?): row dropped"),
    ],
)
def test_bad_rows_are_dropped_with_a_warning_naming_file_and_line(tmp_path, capsys, body, kept_frames, warning):
    path = write_csv(tmp_path / "run", HEADER + body)
    columns, err = read(path, capsys)
    assert f"daqn-plot: warning: {path}, {warning}" in err.splitlines()
    assert columns["frames"].tolist() == kept_frames
    assert all(len(v) == len(kept_frames) for v in columns.values())


def test_bad_metric_cells_are_read_as_missing_with_a_warning(tmp_path, capsys):
    path = write_csv(tmp_path / "run", HEADER + "1000,1,nan,0\n2000,1,inf,x\n3000,1,4,2\n")
    columns, err = read(path, capsys)
    assert err.splitlines() == [
        f"daqn-plot: warning: {path}, line 2: eval_reward cell 'nan' is not finite: read as missing",
        f"daqn-plot: warning: {path}, line 3: eval_reward cell 'inf' is not finite: read as missing",
        f"daqn-plot: warning: {path}, line 3: rooms_discovered cell 'x' is not a number: read as missing",
    ]
    assert columns["frames"].tolist() == [1000, 2000, 3000]
    assert np.isnan(columns["eval_reward"][:2]).all() and columns["eval_reward"][2] == 4.0
    assert np.isnan(columns["rooms_discovered"][1])


def test_many_problems_are_summed_up(tmp_path, capsys):
    path = write_csv(tmp_path / "run", HEADER + "9000,1,,0\n" + "".join(f"{f},1,,0\n" for f in range(1000, 9000, 1000)))
    columns, err = read(path, capsys)
    lines = err.splitlines()
    assert len(lines) == 6 and lines[-1] == f"daqn-plot: warning: {path}: 3 more problem(s) not shown (1 rows kept)"
    assert columns["frames"].tolist() == [9000]


@pytest.mark.parametrize(
    "data, fragment",
    [
        (b"", "empty file, expected a header row"),
        (b"frames,fps,fps\n1000,1,2\n", "header names column(s) ['fps'] more than once"),
        (b"frames,fps\n1000,\xe9\n", "not UTF-8 text (byte at offset 16)"),
        (b'frames,fps\n1000,"' + b"9" * 200_000 + b'"\n', "line 2: not a CSV file (field larger than field limit"),
    ],
)
def test_unreadable_files_are_refused_naming_them(tmp_path, capsys, data, fragment):
    from daqn.plot import read_metrics

    path = tmp_path / "run" / "metrics.csv"
    path.parent.mkdir()
    path.write_bytes(data)
    with pytest.raises(ValueError) as err:
        read_metrics(path)
    assert str(err.value).startswith(str(path)) and fragment in str(err.value)
    assert main([str(tmp_path), "--out", str(tmp_path / "f.png")]) == 2
    assert f"daqn-plot: error: {path}" in capsys.readouterr().err
    assert not (tmp_path / "f.png").exists()


def test_file_without_frames_column_is_refused(tmp_path, capsys):
    path = write_csv(tmp_path / "run", "step,eval_reward\n1,2\n")
    assert main([str(tmp_path), "--out", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err
    assert "x column 'frames' missing" in err and str(path.parent) in err


def test_cli_warns_and_still_draws_a_corrupt_run(multirun, tmp_path, capsys):
    bad = multirun / "2026-12-14" / "12-00-00" / "0" / "metrics.csv"
    bad.write_text(bad.read_text() + "5000,500,99,0\n")  # a resumed run that was not truncated
    out = tmp_path / "fig.png"
    assert main([str(multirun), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"daqn-plot: warning: {bad}, line 12: frames 5000 is below frames 10000 of line 11: row dropped" in err
    assert out.is_file()
