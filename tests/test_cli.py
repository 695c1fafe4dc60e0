"""The command line: the main job writes its plot and a strict-JSON metrics file."""

import json

import pytest

from lmpcil.cli import main


def test_lap_writes_plot_and_metrics(tmp_path):
    out = tmp_path / "lap"
    rc = main(["lap", "--out", str(out), "--laps", "0.05", "--no-progress"])
    assert rc == 0
    assert (out / "lap.png").stat().st_size > 10_000
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["controllers"]) == {"baseline", "mpc"}
    for m in data["controllers"].values():
        assert m["safety_violations"] == 0
        assert m["max_abs_ay"] < 4.0


def test_unknown_subcommand_is_refused(capsys):
    with pytest.raises(SystemExit):
        main(["fly"])
    assert "invalid choice" in capsys.readouterr().err


def test_missing_track_file_is_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "track.txt"
    bad.write_text("not a track")
    rc = main(["lap", "--out", str(tmp_path / "o"), "--track", str(bad), "--no-progress"])
    assert rc == 2
    assert "track.txt" in capsys.readouterr().err


def test_train_and_evaluate_d2_on_a_copied_dataset(tmp_path):
    """`train` accepts any directory in the demo format and writes the documented files."""
    import shutil

    from lmpcil.human import SHIPPED_DEMOS

    data = tmp_path / "mydata"
    shutil.copytree(SHIPPED_DEMOS / "D2", data)
    run = tmp_path / "run"
    rc = main(
        [
            "train",
            "--experiment",
            "d2-indirect",
            "--data",
            str(data),
            "--laps",
            "1",
            "--val-laps",
            "9",
            "--out",
            str(run),
            "--quick",
            "--epochs",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    for name in ("config.json", "checkpoint.pt", "metrics.json", "loss.png", "lap.png"):
        assert (run / name).is_file(), name
    metrics = json.loads((run / "metrics.json").read_text())
    assert {"human", "sl", "mpc_bco"} <= set(metrics)
    # the plant the copied data's meta.json names (CommonRoad's vehicle 1), trained and
    # reported on, recorded beside the figures and in the run's config
    assert metrics["plant"]["name"] == metrics["train_plant"] == "commonroad"
    assert metrics["plant"]["params"]["params_id"] == 1
    assert metrics["plant_from"] == f"the car that {data / 'meta.json'} names"
    assert json.loads((run / "config.json").read_text())["plant"] == metrics["plant"]
    for key in (
        "imitation_sq",
        "imitation_rms_m",
        "safety_violations",
        "max_excursion_m",
        "comfort",
    ):
        assert key in metrics["mpc_bco"] and key in metrics["sl"]
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--run", str(run), "--laps", "9", "--out", str(out)]) == 0
    evaluated = json.loads(out.read_text())
    assert "mpc_bco" in evaluated
    # evaluate defaults to the run's own plant
    assert evaluated["plant"] == metrics["plant"] == evaluated["train_plant"]
    assert evaluated["plant_from"] == "the run's training plant"
    # under named conditions: a narrower lane, and an unseen road with its own D2 drives
    out = tmp_path / "cond.json"
    argv = ["evaluate", "--run", str(run), "--laps", "9", "--windows", "2", "--out", str(out)]
    assert main([*argv, "--condition", "narrow-lane", "unseen-lap"]) == 0
    res = json.loads(out.read_text())["conditions"]
    assert list(res) == ["narrow-lane", "unseen-lap"]
    for cond in res.values():
        assert {"what", "mpc_bco", "human"} <= set(cond)
        assert cond["mpc_bco"]["safety_violations"] >= 0
    assert res["unseen-lap"]["human"]["comfort"] != res["narrow-lane"]["human"]["comfort"]
    assert main([*argv, "--condition", "icy"]) == 2


def test_train_rejects_unknown_laps(tmp_path, capsys):
    rc = main(
        [
            "train",
            "--experiment",
            "d1-static",
            "--laps",
            "11-12",
            "--out",
            str(tmp_path / "r"),
            "--quick",
            "--no-progress",
        ]
    )
    assert rc == 2
    assert "no lap(s) [11, 12]" in capsys.readouterr().err


def test_train_bc_bco_and_evaluate_on_the_commonroad_car(tmp_path):
    """The BC + BCO baseline trains from the CLI; `evaluate --plant commonroad` drives the
    demonstrator's car and says so in its output."""
    run = tmp_path / "run"
    rc = main(
        [
            "train",
            "--experiment",
            "bc-bco",
            "--laps",
            "1",
            "--val-laps",
            "9",
            "--out",
            str(run),
            "--quick",
            "--epochs",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    metrics = json.loads((run / "metrics.json").read_text())
    assert {"human", "bc_bco", "bc_fit"} <= set(metrics)
    assert metrics["bc_fit"]["held_out_loss"] > 0 and metrics["train_plant"] == "commonroad"
    out = tmp_path / "eval.json"
    assert (
        main(
            [
                "evaluate",
                "--run",
                str(run),
                "--laps",
                "9",
                "--plant",
                "commonroad",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    res = json.loads(out.read_text())
    assert res["plant"]["name"] == "commonroad" and res["plant_from"] == "--plant"
    assert res["plant"]["params"]["vehicle"] == "CommonRoad vehicle 1 (Ford Escort)"
    assert "lap_imitation_sq" in res["bc_bco"] and "comfort_after_ts" in res["bc_bco"]


def test_train_on_data_that_names_no_car_is_refused(tmp_path, capsys):
    """`--plant auto` (the default) on a dataset whose meta.json names no car: refused before
    anything runs, saying what to pass; nothing is written. With `--plant nonlinear` the same
    data trains, on the Pacejka plant, and says so; `--eval-plants` adds another car's
    metrics beside it."""
    import shutil

    from lmpcil.human import SHIPPED_DEMOS

    data = tmp_path / "nocar"
    shutil.copytree(SHIPPED_DEMOS / "D1", data)
    meta = json.loads((data / "meta.json").read_text())
    del meta["plant"]
    (data / "meta.json").write_text(json.dumps(meta))
    argv = ["train", "--experiment", "bc", "--laps", "1", "--val-laps", "9", "--quick"]
    argv += ["--data", str(data), "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "dataset 'D1' names no car" in err and "--plant commonroad" in err
    assert "lmpcil identify --data DIR --out car.json" in err
    assert not (tmp_path / "r").exists()
    with pytest.raises(SystemExit):  # a car file that is not there: argparse's error
        main([*argv, "--out", str(tmp_path / "r"), "--plant", str(tmp_path / "car.json")])
    assert "car file" in capsys.readouterr().err
    run = tmp_path / "r2"
    rc = main([*argv, "--out", str(run), "--plant", "nonlinear", "--eval-plants", "commonroad"])
    assert rc == 0
    assert "training plant: nonlinear" in capsys.readouterr().err
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["plant"]["name"] == "nonlinear" and metrics["plant_from"] == "--plant"
    assert metrics["plant"]["params"]["cf"] == 90_000.0
    other = metrics["other_plants"]["commonroad"]
    assert other["plant"]["name"] == "commonroad" and "bc" in other and "human" in other
    assert other["bc"] != metrics["bc"]  # another car, other figures
    assert "history" in metrics and "history" not in other  # the run's, written once
