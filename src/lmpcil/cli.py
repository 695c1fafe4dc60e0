"""Command line: ``lmpcil {reproduce, train, evaluate, sweep, lap, bench, compare, demos,
identify} ...``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ._io import check_target, write_json
from .errors import InvalidInputError, LmpcilError
from .paper import DEFAULT_LANE_WIDTH
from .studies.experiments import EXPERIMENTS, train_keys
from .studies.plant_choice import PLANT_HELP, plant_arg


def _cmd_lap(args) -> int:
    from .studies.lap import run_lap

    res = run_lap(
        Path(args.out),
        args.track,
        args.lane_width,
        tuple(args.controllers),
        args.laps,
        progress=not args.no_progress,
        overwrite=args.overwrite,
        hold_whole_car=args.hold_whole_car,
        lanelets=args.lanelets,
        route=args.route,
    )
    if "road_fit" in res:
        fit = res["road_fit"]
        print(
            f"road {res['track']!r}: {res['track_length_m']:.1f} m "
            f"({'closed' if fit['closed'] else 'open'}), fitted to {fit['vertices']} vertices "
            f"within {fit['max_position_error_m']:.3g} m; lane "
            f"{fit['lane_width_m'][0]:.2f}-{fit['lane_width_m'][1]:.2f} m"
        )
    print(f"lane rows hold the {res['lane_rows_hold']}")
    for name, m in res["controllers"].items():
        print(
            f"{name:>9}: max |d| = {m['max_abs_d_m']:.3f} m, "
            f"violations = {m['safety_violations']}, comfort = {m['comfort']:.2f} m^2/s^3, "
            f"max|a_y| = {m['max_abs_ay']:.2f} m/s^2, {m['ms_per_step']:.1f} ms/step"
        )
    print(f"wrote {Path(args.out) / 'lap.png'} and {Path(args.out) / 'metrics.json'}")
    return 0


def _cmd_bench(args) -> int:
    from .studies.bench import run_benchmark, summarize

    rows = run_benchmark(
        args.out, quick=args.quick, progress=not args.no_progress, overwrite=args.overwrite
    )
    print(summarize(rows))
    print(f"wrote {args.out}")
    return 0


def _cmd_demos_generate(args) -> int:
    from .human import generate_demos
    from .road import load_track

    paths = generate_demos(
        Path(args.out),
        seed=args.seed,
        datasets=tuple(args.datasets),
        laps=args.laps,
        plant=args.plant,
        progress=not args.no_progress,
        track=load_track(args.track),
        overwrite=args.overwrite,
        vehicle=args.vehicle,
        digits=args.digits,
    )
    print(f"wrote {len(paths)} files under {args.out}")
    return 0


def _cmd_demos_export(args) -> int:
    from .human import SHIPPED_DEMOS
    from .human.minari_io import export_minari

    paths = export_minari(
        Path(args.data) if args.data else SHIPPED_DEMOS,
        Path(args.out),
        datasets=None if args.datasets is None else tuple(args.datasets),
        overwrite=args.overwrite,
        track=args.track,
    )
    for p in paths:
        print(f"wrote Minari dataset {p}")
    print(
        f"read them with lmpcil.human.load_minari(DIR), or minari.load_dataset with "
        f"MINARI_DATASETS_PATH={args.out}"
    )
    return 0


def _cmd_identify(args) -> int:
    from .human import check_dataset_track, load_dataset
    from .road import load_track
    from .studies.settings import parse_laps
    from .vehicle.carfile import save_car
    from .vehicle.identify import identify

    check_target(args.out, args.overwrite, kind="file")  # before the fit, not after
    ds = load_dataset(args.data)
    track = None
    if args.track is not None:
        track = load_track(args.track)
        check_dataset_track(ds, track)
    res = identify(
        ds,
        parse_laps(args.laps),
        val_laps=parse_laps(args.val_laps),
        model=args.model,
        track=track,
        max_iter=args.max_iter,
        progress=not args.no_progress,
    )
    rep = res.report
    print(
        f"{res.car.name}: {rep['model']} model, {rep['windows']['fit']} windows of "
        f"{rep['horizon_s']:g} s; loss {rep['optimizer']['loss_start']:.4g} -> "
        f"{rep['optimizer']['loss_final']:.4g} ({rep['optimizer']['iterations']} iterations)"
    )
    print(f"prediction RMS on laps {rep['val_laps']} (3 s windows every 1 s):")
    print(res.table())
    for name in rep["fitted"]:
        start, found = rep["params"]["start"][name], rep["params"]["identified"][name]
        print(f"  {name:>12}: {start:.6g} -> {found:.6g}")
    if res.unidentifiable:
        print("not determined by the data (held at the start values by the prior):")
        for line in res.unidentifiable:
            print(f"  {line}")
    save_car(res.car, args.out)
    print(f"wrote {args.out} (use it with --plant {args.out})")
    return 0


#: ``experiment -> key of its policy's metrics`` in a run (derived from the registry).
_POLICY_KEY = train_keys()


def _cmd_train(args) -> int:
    import torch

    from .human import dataset_dir, load_dataset
    from .road import load_track
    from .studies.plant_choice import choose_plant, model_text, plant_text
    from .studies.runs import save_run
    from .studies.settings import ExperimentSettings, parse_laps
    from .studies.training import train_experiment
    from .vehicle import PLANTS

    torch.set_num_threads(1)
    check_target(args.out, args.overwrite, kind="dir")  # before hours of training, not after
    track = load_track(args.track)
    ddir = dataset_dir(args.data, args.experiment)
    ds = load_dataset(ddir)
    plant, record, origin = choose_plant(args.plant, track, ds)
    others = [choose_plant(spec, track, ds) for spec in args.eval_plants or ()]  # all checked
    from .vehicle import resolve_mpc_model

    _, model_record = resolve_mpc_model(args.mpc_model, meta=ds)  # refused before training
    print(f"training plant: {plant_text(record)} ({origin})", file=sys.stderr)
    print(f"MPC model: {model_text(model_record)}", file=sys.stderr)
    from dataclasses import replace

    settings = ExperimentSettings.quick() if args.quick else ExperimentSettings()
    if record["name"] in PLANTS:  # the settings name the built-in plant; a car file's too
        settings = replace(settings, train_plant=record["name"])
    if args.epochs is not None:
        settings = replace(settings, epochs=args.epochs)
    train_laps, val_laps = parse_laps(args.laps), parse_laps(args.val_laps)
    res = train_experiment(
        args.experiment,
        ds,
        train_laps,
        val_laps,
        settings,
        track,
        progress=not args.no_progress,
        allow_overlap=args.allow_overlap,
        plant=plant,
        mpc_model=args.mpc_model,
        learn_stiffness=args.learn_stiffness,
    )
    key = _POLICY_KEY[args.experiment]
    metrics = _train_metrics(args, res, ds, val_laps, settings, track, (plant, record, origin))
    metrics["history"] = {
        "val_loss": res["history"].val_loss,
        "train_loss": res["history"].train_loss,
        "best_epoch": res["history"].best_epoch,
    }
    metrics["seconds_per_step"] = res["seconds_per_step"]
    metrics["train_plant"] = res["train_plant"]
    metrics["train_plant_record"] = res["train_plant_record"]
    metrics["mpc_model"] = res["mpc_model"]
    if "bc" in res:
        metrics["bc_fit"] = res["bc"]
    if others:
        metrics["other_plants"] = {  # keyed by what --eval-plants gave
            spec: _train_metrics(args, res, ds, val_laps, settings, track, other)
            for spec, other in zip(args.eval_plants, others, strict=True)
        }
    save_run(
        Path(args.out),
        args.experiment,
        str(ddir),
        train_laps,
        val_laps,
        settings,
        res,
        metrics,
        track,
        overwrite=args.overwrite,
        plant=plant,
    )
    print(json.dumps({key: metrics[key], "learned": res["learned"]}, indent=2))
    print(f"metrics on {plant_text(record)}; wrote run to {args.out}")
    return 0


def _train_metrics(args, res: dict, ds, val_laps, settings, track, chosen) -> dict:
    """A trained run's metrics on one plant (``chosen``: :func:`choose_plant`'s triple): the
    policy's, the human's on the same windows and the supervised start's, with the plant's
    record beside them (the training history is the run's, written once by ``train``)."""
    from .studies.evaluation import evaluate

    plant, record, origin = chosen
    key = _POLICY_KEY[args.experiment]
    policy_m, human_m = evaluate(
        res["policy"], ds, val_laps, settings, track, with_laps=False, plant=plant
    )
    metrics = {"plant": record, "plant_from": origin, "human": human_m, key: policy_m}
    if "sl_state" in res:  # the supervised starting point, evaluated the same way
        from .studies.training import make_policy

        model = res["policy"].mpc.vehicle  # the same MPC model as the trained policy
        learn = bool(res.get("learn_stiffness"))
        sl_policy = make_policy(args.experiment, track, ds.lane_width, model, 0, learn)
        sl_policy.head.load_state_dict(res["sl_state"])
        metrics["sl"], _ = evaluate(
            sl_policy, ds, val_laps, settings, track, with_laps=False, plant=plant
        )
        metrics["sl_loss_final"] = res["sl_loss"][-1]
    return metrics


def _laps_trained_on(cfg: dict, ddir: Path, laps: list) -> list:
    """The laps of ``--laps`` the run was trained on (a note on stderr when there are any)."""
    same_data = Path(ddir).resolve() == Path(cfg["data"]).resolve()
    trained = sorted(set(laps) & set(cfg["train_laps"])) if same_data else []
    if trained:
        print(
            f"note: lap(s) {trained} of --laps are laps the run was trained on "
            f"({cfg['data']}, train_laps {cfg['train_laps']}): their metrics are not of unseen "
            "data (recorded as 'laps_trained_on')",
            file=sys.stderr,
        )
    return trained


def _evaluate_conditions(args, policy, cfg: dict, ds, track, settings, laps, plant) -> dict:
    """``evaluate --condition``: each named condition's metrics on ``plant`` (a spec or a
    plant object: :func:`~lmpcil.studies.plant_choice.condition_spec`), printed one line
    each."""
    from .studies.conditions import check_condition, evaluate_condition, get_condition

    key = _POLICY_KEY[cfg["experiment"]]
    windows = 8 if args.windows is None else args.windows
    repeated = sorted({c for c in args.condition if args.condition.count(c) > 1})
    if repeated:
        raise InvalidInputError(
            f"--condition names {', '.join(repeated)} more than once; give each condition "
            "once (each is evaluated on the same seeded windows)"
        )
    conds = [get_condition(c) for c in args.condition]
    for cond in conds:  # all checked before any runs
        check_condition(cond, plant, getattr(ds, "meta", None))
    out: dict = {}
    for cond in conds:
        pol_m, human_m = evaluate_condition(
            policy,
            cfg["experiment"],
            cond,
            ds,
            track,
            settings,
            laps=laps,
            windows=windows,
            plant=plant,
        )
        out[cond.name] = {"what": cond.what, key: pol_m, "human": human_m}
        if pol_m["windows"] < windows:
            print(
                f"note: {cond.name}: --windows {windows} asked, the laps hold "
                f"{pol_m['windows']} (all of them were run; recorded as 'windows')",
                file=sys.stderr,
            )
        print(
            f"{cond.name:>13}: violations {pol_m['safety_violations']}, max excursion "
            f"{pol_m['max_excursion_m']:.3f} m, imitation_sq {pol_m['imitation_sq']:.3f} m^2, "
            f"comfort {pol_m['comfort']:.2f} (human {human_m['comfort']:.2f}) m^2/s^3"
        )
    return out


def _cmd_evaluate(args) -> int:
    """``lmpcil evaluate``: a trained run on whole laps, or under named conditions."""
    import torch

    from .human import dataset_dir, load_dataset
    from .road import load_track
    from .studies.evaluation import evaluate
    from .studies.plant_choice import condition_spec, evaluation_plant, plant_text
    from .studies.runs import check_run_data, load_run
    from .studies.settings import ExperimentSettings, parse_laps

    torch.set_num_threads(1)
    check_target(args.out, args.overwrite, kind="file")
    track = load_track(args.track)
    policy, cfg = load_run(Path(args.run), track)
    ddir = dataset_dir(args.data, cfg["experiment"]) if args.data else Path(cfg["data"])
    ds = load_dataset(ddir)
    other = check_run_data(cfg, ds, track, allow=args.other_data)
    for line in other:
        print(f"note: {line} (--other-data)", file=sys.stderr)
    settings = ExperimentSettings(**cfg["settings"])
    key = _POLICY_KEY[cfg["experiment"]]
    laps = parse_laps(args.laps)
    trained = _laps_trained_on(cfg, ddir, laps)
    if args.windows is not None and not args.condition:
        raise InvalidInputError(
            "--windows sets the windows per --condition; without --condition the run is "
            f"evaluated on its settings' {settings.val_windows} windows and whole laps: give "
            "--condition NAME, or leave --windows out"
        )
    plant, plant_record, origin = evaluation_plant(args.plant, cfg, track, ds)
    print(f"evaluation plant: {plant_text(plant_record)} ({origin})", file=sys.stderr)
    record = {
        "run": str(args.run),
        "data": str(ddir),
        "laps": args.laps,
        "laps_trained_on": trained,
        "plant": plant_record,
        "plant_from": origin,
        "train_plant": cfg.get("plant", {"name": cfg["settings"].get("train_plant")}),
        "other_data": other,
    }
    if args.condition:
        spec = condition_spec(args.plant, cfg, plant, track)
        out = _evaluate_conditions(args, policy, cfg, ds, track, settings, laps, spec)
        write_json(Path(args.out), {**record, "conditions": out})
        print(f"wrote {args.out}")
        return 0
    pol_m, human_m = evaluate(policy, ds, laps, settings, track, with_laps=True, plant=plant)
    write_json(Path(args.out), {**record, key: pol_m, "human": human_m})
    print(json.dumps({key: pol_m, "human": human_m}, indent=2))
    return 0


def _cmd_reproduce(args) -> int:
    from .studies.parallel import default_workers
    from .studies.reproduction import reproduce

    workers = default_workers() if args.workers is None else args.workers
    res = reproduce(
        Path(args.out),
        Path(args.data) if args.data else None,
        quick=args.quick,
        progress=not args.no_progress,
        seeds=args.seeds,
        train_plant=args.train_plant,
        workers=workers,
        address=args.address,
        track_path=args.track,
        conditions=None if args.conditions is None else tuple(args.conditions),
        likeness=not args.no_likeness,
        transfer=not args.no_transfer,
        ladders=None if args.ladders is None else tuple(args.ladders),
        overwrite=args.overwrite,
        offline=False if args.no_offline else None,
    )
    print((Path(args.out) / "REPORT.md").read_text())
    print(f"wrote {args.out}/REPORT.md and results.json in {res['wall_s']:.0f} s")
    return 0


def _cmd_baselines(args) -> int:
    from .studies.offline import baselines_beside

    res = baselines_beside(
        args.results,
        Path(args.out),
        quick=args.quick,
        progress=not args.no_progress,
        overwrite=args.overwrite,
        workers=args.workers,
    )
    for v in res["verdicts"]:
        if v["other"].startswith("d3rlpy"):
            pre = "D2 " if v["table"] == "d2" else ""
            print(
                f"{v['plant']:10s} {pre}{v['policy']:16s} vs {v['other']:13s} "
                f"{v['metric']:18s} {v['value']:10.4g} {v['other_value']:10.4g} {v['verdict']}"
            )
    print(f"wrote {args.out}/REPORT.md and results.json in {res['offline']['wall_s']:.0f} s")
    return 0


def _cmd_sweep(args) -> int:
    from .studies.sweep import run_sweep

    res = run_sweep(
        args.config,
        args.out,
        workers=args.workers,
        address=args.address,
        resume=args.resume,
        progress=not args.no_progress,
    )
    print((Path(args.out) / "REPORT.md").read_text())
    failed = sum(r["status"] != "ok" for r in res["rows"])
    print(
        f"wrote {Path(args.out) / 'REPORT.md'} and results.json ({len(res['rows'])} points, "
        f"{failed} failed) in {res['wall_s']:.0f} s"
    )
    if res.get("all_failed"):
        print(
            f"lmpcil: error: every point of the sweep failed ({res['failed']} of "
            f"{len(res['rows'])}); their errors are in {Path(args.out) / 'REPORT.md'}",
            file=sys.stderr,
        )
        return 1
    return 0


def _cmd_compare(args) -> int:
    from .studies.compare import run_comparison

    run_comparison(
        Path(args.out), quick=args.quick, progress=not args.no_progress, overwrite=args.overwrite
    )
    print((Path(args.out) / "REPORT.md").read_text())
    print(f"wrote {Path(args.out) / 'REPORT.md'} and {Path(args.out) / 'results.json'}")
    return 0


def _add_overwrite(p: argparse.ArgumentParser) -> None:
    """The ``--overwrite`` flag of every command that writes an ``--out``."""
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --out (only once the new output is complete)",
    )


def _add_lap_parser(sub: argparse._SubParsersAction) -> None:
    """The ``lap`` command: a closed-loop lap of the baseline and the QP-MPC."""
    p = sub.add_parser("lap", help="closed-loop lap of the baseline controller and the QP-MPC")
    p.add_argument("--out", default="out/lap", help="output directory (lap.png, metrics.json)")
    p.add_argument(
        "--track",
        default=None,
        help="track JSON file, or a CommonRoad scenario (.xml/.pb, extra 'commonroad') with "
        "--lanelets or --route (default: the shipped lap)",
    )
    p.add_argument(
        "--lanelets",
        type=int,
        nargs="+",
        default=None,
        metavar="ID",
        help="a CommonRoad scenario's lanelets to drive, in driving order",
    )
    p.add_argument(
        "--route",
        type=int,
        nargs=2,
        default=None,
        metavar=("START", "GOAL"),
        help="a CommonRoad scenario's lanelets from START to GOAL along successors "
        "(START = GOAL: a loop)",
    )
    p.add_argument(
        "--lane-width",
        type=float,
        default=None,
        help=f"lane width [m] (default: the road's own width, per station, when it has one, "
        f"as a CommonRoad road has; else {DEFAULT_LANE_WIDTH} m)",
    )
    p.add_argument(
        "--controllers", nargs="+", default=["baseline", "mpc"], choices=["baseline", "mpc"]
    )
    p.add_argument(
        "--laps",
        type=float,
        default=1.0,
        help="laps to drive (fraction allowed; at most 1 on an open road)",
    )
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.add_argument(
        "--hold-whole-car",
        action="store_true",
        help="lane rows hold the whole car, |d| <= (w - car width)/2, instead of its centre "
        "of gravity",
    )
    p.set_defaults(func=_cmd_lap)


def _add_bench_parser(sub: argparse._SubParsersAction) -> None:
    """The ``bench`` command: the QP-MPC layer's benchmark."""
    p = sub.add_parser("bench", help="benchmark the differentiable QP-MPC layer (JSON rows)")
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument("--quick", action="store_true", help="reduced grid (smoke test)")
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.set_defaults(func=_cmd_bench)


def _add_train_parser(sub: argparse._SubParsersAction) -> None:
    """The ``train`` command: one experiment's policy on demonstrations."""
    p = sub.add_parser("train", help="train an MPC-BCO or BCO policy on demonstrations")
    p.add_argument(
        "--experiment",
        required=True,
        choices=list(EXPERIMENTS),
        help="; ".join(f"{e.name}: {e.what}" for e in EXPERIMENTS.values()),
    )
    p.add_argument("--data", default="data/demos", help="dataset dir, or a root with D1/ D2/")
    p.add_argument("--laps", default="1-2", help="training laps, e.g. 1-2")
    p.add_argument("--val-laps", default="9-10", help="held-out laps for validation")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--epochs", type=int, default=None, help="training epochs (>= 1)")
    p.add_argument(
        "--allow-overlap",
        action="store_true",
        help="allow training laps that are also validation laps (refused without it)",
    )
    p.add_argument("--quick", action="store_true")
    p.add_argument(
        "--plant",
        default="auto",
        type=plant_arg,
        metavar="PLANT",
        help=f"closed-loop training plant, and the one its metrics are on: {PLANT_HELP}; a "
        "dataset whose meta.json names no car is refused under auto (say which car)",
    )
    p.add_argument(
        "--eval-plants",
        nargs="+",
        default=None,
        type=plant_arg,
        metavar="PLANT",
        help="also evaluate the policy on these plants (same forms as --plant), recorded "
        "under 'other_plants' in metrics.json",
    )
    p.add_argument(
        "--mpc-model",
        default="paper",
        metavar="MODEL",
        help="the parameters of the MPC's model: paper (default: VehicleParams(), the "
        "reproduction's), auto (the known car the dataset's meta.json names), or a car file "
        "(.json, e.g. by `lmpcil identify --model linear-bicycle`); recorded in config.json "
        "and metrics.json",
    )
    p.add_argument(
        "--learn-stiffness",
        action="store_true",
        help="MPC-BCO also learns the model term stiffness_scale (a factor of both cornering "
        "stiffnesses of the MPC's model), recorded under 'learned'",
    )
    p.add_argument(
        "--track", default=None, help="track JSON file of the demonstrations (default: shipped)"
    )
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.set_defaults(func=_cmd_train)


def _add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    """The ``evaluate`` command: closed-loop evaluation of a trained run."""
    p = sub.add_parser("evaluate", help="closed-loop evaluation of a trained run")
    p.add_argument("--run", required=True)
    p.add_argument("--data", default=None, help="dataset dir (default: the run's)")
    p.add_argument("--laps", default="9-10")
    p.add_argument("--out", required=True, help="JSON file to write")
    p.add_argument(
        "--plant",
        default=None,
        type=plant_arg,
        metavar="PLANT",
        help=f"evaluation plant (default: the plant the run was trained on): {PLANT_HELP}",
    )
    p.add_argument(
        "--track", default=None, help="track JSON file of the demonstrations (default: shipped)"
    )
    p.add_argument(
        "--condition",
        nargs="+",
        default=None,
        metavar="NAME",
        help="evaluate under these named conditions (unseen roads and stresses: nominal, "
        "displaced, narrow-lane, low-friction, heavy-load, cross-slope, sensor-noise, "
        "unseen-lap, unseen-road; see the docs' Generalization page); --laps are then the "
        "training road's laps the windows come from",
    )
    p.add_argument(
        "--windows",
        type=int,
        default=None,
        help="random 10 s windows per --condition (default 8; all the laps hold when they "
        "hold fewer, the count run recorded)",
    )
    _add_overwrite(p)
    p.add_argument(
        "--other-data",
        action="store_true",
        help="evaluate on data or a track other than the run's (another lane width or road); "
        "refused without it, and the report names the differences",
    )
    p.set_defaults(func=_cmd_evaluate)


def _add_baselines_parser(sub: argparse._SubParsersAction) -> None:
    """The ``baselines`` command: d3rlpy's BC and TD3+BC beside a finished reproduction."""
    p = sub.add_parser(
        "baselines",
        help="d3rlpy's BC and TD3+BC as rows of a finished reproduction's tables (the "
        "'baselines' extra)",
    )
    p.add_argument("--results", required=True, help="a reproduction's results.json")
    p.add_argument("--out", required=True)
    p.add_argument("--quick", action="store_true", help="for a quick reproduction's results")
    p.add_argument("--workers", type=int, default=1, help="runs at once (processes or Ray)")
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.set_defaults(func=_cmd_baselines)


def _add_reproduce_parser(sub: argparse._SubParsersAction) -> None:
    """The ``reproduce`` command: the paper's tables and the D2 study."""
    p = sub.add_parser("reproduce", help="the paper's tables and the D2 study (main job)")
    p.add_argument("--out", required=True)
    p.add_argument("--data", default=None, help="root with D1/ and D2/ (default: shipped)")
    p.add_argument("--quick", action="store_true", help="reduced sizes (under 10 minutes)")
    p.add_argument(
        "--seeds", type=int, default=None, help="seeds; tables as mean and sd (default 3, quick 1)"
    )
    p.add_argument(
        "--train-plant",
        default="commonroad",
        choices=["commonroad", "nonlinear", "commonroad-reference"],
        help="closed-loop training plant of every closed-loop policy (default: the "
        "demonstrator's car; nonlinear: the Pacejka plant)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="parallel workers (default: the machine's cores; a local Ray instance when Ray "
        "is installed, else local processes; 1 runs in this process)",
    )
    p.add_argument("--address", default=None, help="address of a running Ray cluster")
    p.add_argument(
        "--track", default=None, help="track JSON file of the demonstrations (default: shipped)"
    )
    p.add_argument(
        "--conditions",
        nargs="*",
        default=None,
        metavar="NAME",
        help="conditions of the generalization table (default: all; none given: no table)",
    )
    p.add_argument(
        "--ladders",
        nargs="*",
        default=None,
        metavar="STRESS",
        help="stress ladders (lmpcil.studies.ladders: displaced, narrow-lane, low-friction, "
        "cross-slope, sensor-noise, wind-gust, speed; default: all, quick: none; none given: "
        "no ladder)",
    )
    p.add_argument(
        "--no-likeness", action="store_true", help="skip the human-likeness discriminator test"
    )
    p.add_argument(
        "--no-transfer",
        action="store_true",
        help="skip the transfer section (policies trained on vehicle 1 drive CommonRoad's "
        "vehicles 2 and 3, the MPC's model left at car A, switched to B known, B identified)",
    )
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.add_argument(
        "--no-offline",
        action="store_true",
        help="leave out the d3rlpy rows (run by default when the 'baselines' extra is installed)",
    )
    p.set_defaults(func=_cmd_reproduce)


def _add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    """The ``sweep`` command: a grid of training runs."""
    p = sub.add_parser("sweep", help="a grid of training runs (in process, or on Ray)")
    p.add_argument("--config", required=True, help="sweep TOML file (see examples/)")
    p.add_argument(
        "--out", required=True, help="output directory (runs/, results.json, REPORT.md, sweep.png)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="parallel workers: 1 runs in this process; more start a local Ray "
        "instance (the 'sweep' extra), or local processes without Ray",
    )
    p.add_argument("--address", default=None, help="address of a running Ray cluster")
    p.add_argument("--resume", action="store_true", help="keep the complete points of --out")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd_sweep)


def _add_compare_parser(sub: argparse._SubParsersAction) -> None:
    """The ``compare`` command: QP-MPC versus NLP-MPC."""
    p = sub.add_parser("compare", help="QP-MPC vs NLP-MPC study (needs the 'nlp' extra)")
    p.add_argument("--out", required=True, help="output directory (REPORT.md, results.json)")
    p.add_argument("--quick", action="store_true", help="300-step closed loop, 4 learning steps")
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.set_defaults(func=_cmd_compare)


def _add_demos_parser(sub: argparse._SubParsersAction) -> None:
    """The ``demos`` command and its ``generate`` and ``export`` subcommands."""
    p = sub.add_parser("demos", help="synthetic human demonstrations")
    demo_sub = p.add_subparsers(dest="demos_command", required=True)
    g = demo_sub.add_parser("generate", help="(re)generate D1/D2 with the human driver model")
    g.add_argument("--out", default="data/demos")
    g.add_argument("--seed", type=int, default=2022)
    g.add_argument("--datasets", nargs="+", default=["D1", "D2"], choices=["D1", "D2"])
    g.add_argument("--laps", type=int, default=10)
    g.add_argument("--plant", default="commonroad", choices=["commonroad", "nonlinear"])
    g.add_argument(
        "--vehicle",
        type=int,
        default=1,
        choices=[1, 2, 3, 4],
        help="CommonRoad vehicle of the multi-body car: 1 Ford Escort (default, the shipped "
        "data), 2 BMW 320i, 3 VW Vanagon (4, the truck, has no multi-body model)",
    )
    g.add_argument(
        "--track", default=None, help="track JSON file, a lap or an open road (default: shipped)"
    )
    g.add_argument(
        "--digits",
        type=int,
        default=9,
        help="significant digits of the lap files (6-17; default 9, the shipped data's; 17 "
        "keeps every float exactly, for bit-for-bit replays)",
    )
    g.add_argument("--no-progress", action="store_true")
    _add_overwrite(g)
    g.set_defaults(func=_cmd_demos_generate)
    x = demo_sub.add_parser(
        "export", help="export demonstrations to another format (Minari; the 'minari' extra)"
    )
    x.add_argument("--format", required=True, choices=["minari"])
    x.add_argument("--data", default=None, help="root with D1/ D2/, or one dataset directory")
    x.add_argument(
        "--datasets",
        nargs="+",
        default=None,
        metavar="NAME",
        help="datasets to export (default: every dataset under --data, or the one --data is)",
    )
    x.add_argument("--out", required=True, help="Minari datasets root to write")
    x.add_argument(
        "--track",
        default=None,
        help="track JSON file the datasets were recorded on (default: shipped); their "
        "environment drives it",
    )
    _add_overwrite(x)
    x.set_defaults(func=_cmd_demos_export)


def _add_identify_parser(sub: argparse._SubParsersAction) -> None:
    """The ``identify`` command: a car's parameters fitted to its demonstrations."""
    p = sub.add_parser("identify", help="identify the car that drove demonstrations (car file)")
    p.add_argument("--data", required=True, help="dataset directory (holding meta.json)")
    p.add_argument("--laps", default="1-2", help="laps fitted to, e.g. 1-2")
    p.add_argument("--val-laps", default="9-10", help="held-out laps of the report")
    p.add_argument(
        "--model",
        default="pacejka",
        choices=["pacejka", "linear-bicycle"],
        help="pacejka: the Pacejka plant (mass, inertia, axle distances, tires, steering lag); "
        "linear-bicycle: the MPC's model (cornering stiffnesses)",
    )
    p.add_argument(
        "--track",
        default=None,
        help="track JSON file of the demonstrations (default: the laps' curvature column)",
    )
    p.add_argument("--max-iter", type=int, default=100, help="optimizer iterations at most")
    p.add_argument("--out", required=True, help="car file to write (JSON)")
    p.add_argument("--no-progress", action="store_true")
    _add_overwrite(p)
    p.set_defaults(func=_cmd_identify)


def build_parser() -> argparse.ArgumentParser:
    """The ``lmpcil`` argument parser."""
    parser = argparse.ArgumentParser(prog="lmpcil", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_lap_parser(sub)
    _add_bench_parser(sub)
    _add_train_parser(sub)
    _add_evaluate_parser(sub)
    _add_reproduce_parser(sub)
    _add_baselines_parser(sub)
    _add_sweep_parser(sub)
    _add_compare_parser(sub)
    _add_demos_parser(sub)
    _add_identify_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``lmpcil`` command."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except LmpcilError as exc:
        print(f"lmpcil: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "lmpcil: interrupted; nothing half-written is left (outputs appear only when complete)",
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
