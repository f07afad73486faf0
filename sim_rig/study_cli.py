"""``sim-rig study``: offline stiction study (metrics, plots, the thesis table, DE tuning)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from plc_runtime.blocks import COMPENSATORS, BlockParamError

from .ensemble import Ensemble
from .grid_painter import GridPainter
from .loop import LoopSpec, Traces
from .moves_study import MOVES_FAMILY, PHASE_S, moves_markdown, moves_table
from .plant import TankParams, TransmitterParams
from .plots import plot_run
from .progress import Progress
from .report import (
    LABELS,
    bound_rule_table,
    metrics_table,
    table_7_9,
    table_7_10,
    var_summary,
)
from .scenarios import (
    CASES,
    RIG_MODELS,
    THESIS_COMPENSATORS,
    get_scenario,
    scenario_names,
    thesis_params,
)
from .study import StudyResult, StudySettings, compare, prepare_tuning, retune_pi, tune
from .study_table import add_table_options, run_table, sections, table_panels


def parse_param(text: str) -> tuple[str, Any]:
    """``k=v``: numbers, comma-separated number lists, true/false, or a bare word."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--param expects key=value, got {text!r}")
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key:
        raise argparse.ArgumentTypeError(f"--param has an empty name in {text!r}")
    if raw.lower() in ("true", "false"):
        return key, raw.lower() == "true"
    try:
        if "," in raw:
            return key, [float(x) for x in raw.split(",")]
        return key, float(raw)
    except ValueError:
        if "," in raw:
            raise argparse.ArgumentTypeError(
                f"--param {key}: list items must be numbers, got {raw!r}"
            ) from None
        return key, raw


def add_loop_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("plant and loop")
    g.add_argument("--gain", type=float, default=8.9, help="plant gain K, cm/%% (default 8.9)")
    g.add_argument("--tau-s", type=float, default=319.8, help="plant time constant, s")
    g.add_argument("--integrating", action="store_true", help="integrating tank (constant outflow)")
    g.add_argument(
        "--valve-lag-s",
        type=float,
        default=TankParams.model_fields["valve_lag_s"].default,
        help="healthy valve (E/P + actuator) first-order lag, s (default %(default)s; "
        "docs/thesis-reproduction.md: the thesis gives none)",
    )
    g.add_argument("--noise-ma", type=float, default=0.005, help="transmitter noise, mA rms")
    g.add_argument("--dt", type=float, default=0.2, help="scan period, s (default 0.2)")
    g.add_argument("--kc", type=float, default=4.0, help="PI gain, %%/cm")
    g.add_argument("--ti-s", type=float, default=12.0, help="PI integral time, s")
    g.add_argument(
        "--settle-s",
        type=float,
        default=3000.0,
        help="uncompensated settling time before the compensator is switched on, s",
    )
    g.add_argument(
        "--run-s",
        type=float,
        default=500.0,
        help="time with the compensator on; the window is its end, s",
    )
    g.add_argument("--window", type=int, default=1000, help="metric window, samples")
    g.add_argument("--seed", type=int, default=1, help="noise seed")


def settings_from(args: argparse.Namespace) -> StudySettings:
    spec = LoopSpec(
        dt=args.dt,
        tank=TankParams(
            gain_cm_per_pct=args.gain,
            tau_s=args.tau_s,
            integrating=args.integrating,
            valve_lag_s=args.valve_lag_s,
        ),
        transmitter=TransmitterParams(noise_ma=args.noise_ma),
        pi={"kc": args.kc, "ti_s": args.ti_s},
    )
    return StudySettings(
        settle_s=args.settle_s, run_s=args.run_s, window=args.window, seed=args.seed, spec=spec
    )


def add_parser(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "study",
        help="offline closed-loop stiction study",
        description="Run the offline closed loop and print the Table 7.9 metrics "
        "(ISE%%, max_e%%, Var%%, E%%, SA) over the last window.",
    )
    p.add_argument(
        "--scenario",
        default="kano/undershoot",
        help=f"stiction scenario (default kano/undershoot): {', '.join(scenario_names())}",
    )
    p.add_argument(
        "--compensator",
        default="none",
        help=f"compensator: {', '.join(COMPENSATORS)} (default none)",
    )
    p.add_argument(
        "--param",
        action="append",
        type=parse_param,
        default=[],
        metavar="K=V",
        help="compensator parameter (repeat; lists comma-separated: weights=5,5,-4.3,1.4)",
    )
    p.add_argument(
        "--thesis-params",
        action="store_true",
        help="use the thesis' Chapter 7 parameters for this compensator and scenario",
    )
    p.add_argument(
        "--estimate",
        metavar="scenario|REPORT.json",
        help="S and J for a moves method (two_move, three_move, ...) not given by --param: "
        "'scenario' (the injected values) or a diagnosis JSON (plc-runtime diagnose --json)",
    )
    p.add_argument("--json", action="store_true", help="print JSON (no progress bar)")
    p.add_argument("--plot", type=Path, help="write a PNG of PV/SP, OP and stem position")
    p.add_argument(
        "--table",
        action="store_true",
        help="every compensator x scenario x model with the thesis' parameters",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("study-output"),
        help="--table output folder (Markdown table + one PNG per compensator)",
    )
    add_table_options(p)
    p.add_argument(
        "--robustness",
        action="store_true",
        help="every Table 7.9 compensator on --rigs randomly perturbed rigs per scenario (K, tau, "
        "S, J ±30 %%, set-point change, load step): Var%% median / p10 / failures, box plots "
        "in --out",
    )
    p.add_argument("--rigs", type=int, default=1000, help="--robustness: rigs per scenario")
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="--robustness: scenarios run in this many processes (same numbers; default: CPUs)",
    )
    p.add_argument(
        "--robustness-scenarios",
        default="",
        help="--robustness: comma-separated scenarios (default: every rig scenario)",
    )
    p.add_argument("--tune", choices=["de"], help="tune the compensator's parameters by DE")
    p.add_argument(
        "--target",
        choices=["compensator", "pi"],
        default="compensator",
        help="with --tune: what DE tunes: the compensator's parameters (default) or the PI's "
        "Kc and Ti with no compensator (thesis section 6.2)",
    )
    p.add_argument(
        "--robust",
        type=int,
        default=0,
        metavar="N",
        help="with --tune de: maximise the 10th percentile of ISE%% (reduction against the "
        "same rig uncompensated) over N rigs perturbed ±30 %% (K, tau, S, J; seeded) instead of "
        "the nominal rig's ISE",
    )
    p.add_argument("--population", type=int, default=20)
    p.add_argument("--generations", type=int, default=10)
    p.add_argument(
        "--recording",
        type=Path,
        help="compute the metrics of the last --window scans of a recording instead",
    )
    p.add_argument(
        "--reference",
        type=Path,
        help="with --recording: the uncompensated recording (for ISE%%, Var%%, max_e%%)",
    )
    p.add_argument(
        "--healthy", type=Path, help="with --recording: the no-stiction recording (for E%%)"
    )
    p.add_argument(
        "--fir-bound", type=float, default=None, help="DE-FIR weight bound (default 5: [-5, 5])"
    )
    add_loop_options(p)


def run(args: argparse.Namespace) -> int:
    try:
        if args.recording is not None:
            return _run_recording(args)
        settings = settings_from(args)
        if args.robust and not args.tune:
            raise ValueError("--robust N goes with --tune de")
        if args.table:
            return _run_table(args, settings)
        if args.robustness:
            return _run_robustness(args, settings)
        if args.tune:
            return _run_tune(args, settings)
        return _run_single(args, settings)
    except (ValueError, BlockParamError) as exc:
        print(f"sim-rig study: error: {exc}", file=sys.stderr)
        return 2


def _run_robustness(args: argparse.Namespace, settings: StudySettings) -> int:
    from . import robustness as R

    if not 1 <= args.rigs <= 100_000:
        raise ValueError(f"--rigs must be 1..100000, got {args.rigs}")
    names = [n.strip() for n in args.robustness_scenarios.split(",") if n.strip()]
    for n in names:
        get_scenario(n)  # raises on an unknown name
    st = R.RobustnessSettings(rigs=args.rigs, seed=settings.seed, spec=settings.spec)
    from plc_runtime.blocks.jit import load

    load()  # batches of --rigs loops: compiled from the first
    t0 = time.perf_counter()
    if not 1 <= args.workers <= 64:
        raise ValueError(f"--workers must be 1..64, got {args.workers}")
    if args.tune == "de":
        return _run_robust_tunings(args, settings, st, names)
    rows = R.run(st, names or None, workers=args.workers)
    elapsed = time.perf_counter() - t0
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    text = R.markdown(rows, st)
    (out / "robustness.md").write_text(text, encoding="utf-8")
    png = R.box_plots(rows, out / "robustness.png")
    payload = {
        "rigs": st.rigs,
        "seconds": elapsed,
        "rows": [{"scenario": r.scenario, "compensator": r.compensator, **r.summary} for r in rows],
        "plot": str(png),
    }
    _emit(args, payload, text + f"\n{elapsed:.1f} s; box plots: {png}")
    return 0


def _run_robust_tunings(
    args: argparse.Namespace, settings: StudySettings, st: Any, names: list[str]
) -> int:
    """``--robustness --tune de [--robust N]``: nominal against robust DE tunings per scenario,
    judged on the --rigs perturbed rigs (docs/robustness.md)."""
    from . import robustness as R

    comp = "de_fir" if args.compensator == "none" else args.compensator
    n = args.robust or 20
    t0 = time.perf_counter()
    rows = R.compare_tunings(st, settings, names or None, comp, n)
    elapsed = time.perf_counter() - t0
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    text = R.tunings_markdown(rows, st)
    (out / "robust-tuning.md").write_text(text, encoding="utf-8")
    payload = {
        "rigs": st.rigs,
        "robust_rigs": n,
        "seconds": elapsed,
        "rows": [
            {
                "scenario": r.scenario,
                "compensator": r.compensator,
                "nominal": {**r.nominal.summary, "params": r.nominal_params},
                "robust": {**r.robust.summary, "params": r.robust_params},
                "tune_s": list(r.tune_s),
            }
            for r in rows
        ],
    }
    _emit(args, payload, text + f"\n{elapsed:.1f} s; written: {out / 'robust-tuning.md'}")
    return 0


def _emit(args: argparse.Namespace, payload: Any, text: str) -> None:
    if args.json:
        print(json.dumps(payload, indent=2))
    else:
        print(text)


def _run_single(args: argparse.Namespace, settings: StudySettings) -> int:
    scenario = get_scenario(args.scenario)
    params: dict[str, Any] = dict(args.param)
    if args.thesis_params:
        if not scenario.rig or args.compensator == "none":
            raise ValueError("--thesis-params needs a rig scenario and a compensator")
        given = thesis_params(scenario.model, scenario.case)
        if args.compensator not in given:
            raise ValueError(
                f"the thesis gives no parameters for {args.compensator!r} (Chapter 7 has them "
                f"for {', '.join(given)}); give them with --param"
                + (" or --estimate" if args.compensator in MOVES_FAMILY else "")
            )
        params = {**given[args.compensator], **params}
    if args.estimate is not None:
        from .estimate import estimated_params

        params = {**estimated_params(args.compensator, args.estimate, scenario), **params}
    if args.compensator not in COMPENSATORS:
        raise ValueError(
            f"unknown compensator {args.compensator!r}; accepted: {', '.join(COMPENSATORS)}"
        )
    # validate before the (long) settling run
    from plc_runtime.blocks import make_compensator

    make_compensator(args.compensator, settings.spec.dt, 1, **params)
    results = compare(
        [scenario], [(args.compensator, [params])], settings, keep_traces=args.plot is not None
    )
    r = results[0]
    if args.plot is not None and r.traces is not None:
        plot_run(
            r.traces,
            args.plot,
            f"{scenario.name}: {LABELS.get(r.compensator)} {params}",
            switch_s=settings.settle_s,
            last_s=settings.run_s + 600.0,
        )
    payload = _result_json(r, settings)
    _emit(args, payload, metrics_table(results) + (f"\nplot: {args.plot}" if args.plot else ""))
    return 0


def _result_json(r: StudyResult, settings: StudySettings) -> dict[str, Any]:
    d = r.as_dict()
    d["window_samples"] = settings.window
    d["dt_s"] = settings.spec.dt
    d["settle_s"] = settings.settle_s
    d["run_s"] = settings.run_s
    return d


BOUND_RULE = {"saturate_to_bound": True}


def full_table(
    settings: StudySettings,
    progress: Progress | None = None,
    offset: int = 0,
    of: int = 1,
    keep_traces: bool = True,
) -> list[StudyResult]:
    """Every thesis compensator in every rig scenario of both models, with Chapter 7 params."""
    results: list[StudyResult] = []
    parts = len(RIG_MODELS) * of
    for m, model in enumerate(RIG_MODELS):
        scs = [get_scenario(f"{model}/{c}") for c in CASES]
        comps: list[tuple[str, list[dict[str, Any]]]] = [("none", [{}] * len(scs))]
        comps += [(c, [thesis_params(model, s.case)[c] for s in scs]) for c in THESIS_COMPENSATORS]
        step = len(comps)

        def report(done: int, total: int, m: int = m, step: int = step) -> None:
            if progress:
                progress((offset * len(RIG_MODELS) + m) * step + done, parts * step)

        results += compare(scs, comps, settings, keep_traces=keep_traces, progress=report)
    return results


def _runs(rows: list[Any], compensator: str) -> list[tuple[str, Traces]]:
    """(scenario, traces) of one compensator's rows, for its grid of panels."""
    return [(r.scenario, r.traces) for r in rows if r.compensator == compensator and r.traces]


def _run_table(args: argparse.Namespace, settings: StudySettings) -> int:
    from plc_runtime.blocks.jit import load

    out: Path = args.out
    # a second process draws the figures while this one runs (sim_rig/grid_painter.py); it
    # starts first, so that it imports matplotlib while this one loads its kernels
    painter = GridPainter(table_panels(args))
    try:
        load()  # thousands of batch runs: compiled from the first (not JIT_MIN_WORK steps)
        t0 = time.perf_counter()
        progress = Progress("table", enabled=None if not args.json else False)
        bound = dataclasses.replace(
            settings, stiction_options={**settings.stiction_options, **BOUND_RULE}
        )
        family: list[Any] = []
        family_s = queue_s = 0.0

        def moves(subset: bool) -> None:
            """The moves family (not for a narrowed table): run, and its grids queued."""
            nonlocal family, family_s
            t1 = time.perf_counter()
            out.mkdir(parents=True, exist_ok=True)
            family = [] if subset else moves_table(settings, keep_traces=True)
            for comp in MOVES_FAMILY:
                if runs := _runs(family, comp):
                    painter.draw(
                        runs,
                        out / f"{comp}.png",
                        f"{LABELS[comp]} (S, J as injected); dashed: compensator on; "
                        f"SP step at +{PHASE_S:.0f} s, load step at +{2 * PHASE_S:.0f} s",
                        switch_s=settings.settle_s,
                        last_s=3 * PHASE_S + 300.0,
                    )
            family_s = time.perf_counter() - t1

        def thesis(default: Ensemble) -> None:
            """Table 7.9's grids (the first seed, with traces) queued."""
            nonlocal queue_s
            t1 = time.perf_counter()
            for comp in ("none", *THESIS_COMPENSATORS):
                if runs := _runs(default.first, comp):
                    painter.draw(
                        runs,
                        out / f"{comp}.png",
                        f"{LABELS[comp]} (thesis Chapter 7 parameters, seed {settings.seed}); "
                        "dashed: compensator on",
                        switch_s=settings.settle_s,
                    )
            queue_s = time.perf_counter() - t1

        ensemble = run_table(args, settings, bound, progress, before=moves, between=thesis)
        medians, alternative = ensemble.default.medians(), ensemble.bound.medians()
        elapsed = time.perf_counter() - t0 - family_s - queue_s  # the two ensembles' runs
        t2 = time.perf_counter()
        pngs = painter.finish()
        plots_s = time.perf_counter() - t2  # the wait for the figures after the runs
    finally:
        painter.close()
    if painter.failure:
        print(
            f"note: figures drawn in this process ({painter.failure.splitlines()[-1]})",
            file=sys.stderr,
        )
    md = _table_markdown(medians, alternative, settings, elapsed, ensemble.seeds)
    extra_md, extra_json = sections(ensemble, settings)
    family_md = (
        "\n## The Chapter 2 family on the rig (moves methods, +/- knocker)\n\n"
        "Protocol of `sim_rig/moves_study.py`: switched on after the settle; Var%, ISE%, E% "
        "over the last window of the first 1000 s; settle = time after which |SP - PV| stays "
        "below 0.5 cm until 1000 s; SP step to 17 cm at 1000 s, a leak of 0.02 cm/s at 2000 s; "
        "mean |e| over the second half of each; moves/h = stem movements per hour over the "
        f"3000 s. Knocker: Table 7.3 parameters. Ran in {family_s:.1f} s.\n\n"
        + moves_markdown(family)
    )
    md += extra_md + ("" if ensemble.subset else family_md)
    (out / "table.md").write_text(md, encoding="utf-8")
    payload = {
        "elapsed_s": elapsed,
        "results": [_result_json(r, settings) for r in medians],
        "results_saturate_to_bound": [_result_json(r, bound) for r in alternative],
        "ensemble": extra_json,
        "moves_family": [
            {k: v for k, v in dataclasses.asdict(r).items() if k != "traces"} for r in family
        ],
        "table": str(out / "table.md"),
        "plots": [str(p) for p in pngs],
        "plots_s": plots_s,
    }
    _emit(args, payload, md + f"\nwritten: {out / 'table.md'}, {len(pngs)} PNGs in {out}/")
    return 0


def _table_markdown(
    results: list[StudyResult],
    alternative: list[StudyResult],
    settings: StudySettings,
    elapsed: float,
    seeds: list[int] | None = None,
) -> str:
    s = settings
    seeds = seeds or [s.seed]
    seed_text = (
        f"seed {seeds[0]}"
        if len(seeds) == 1
        else f"medians over {len(seeds)} noise seeds ({seeds[0]}–{seeds[-1]})"
    )
    t = s.spec.tank
    head = (
        "## Table 7.9 reproduction (ours (thesis))\n\n"
        f"Plant: K = {t.gain_cm_per_pct} cm/%, tau = {t.tau_s} s, Hd = {t.head_offset_cm} cm, "
        f"{'integrating' if t.integrating else 'self-regulating'}, valve lag {t.valve_lag_s} s; "
        f"PI Kc = {s.spec.pi['kc']} %/cm, Ti = {s.spec.pi['ti_s']} s; "
        f"Ts = {s.spec.dt} s (our reading: the thesis states no sample time); "
        f"noise {s.spec.transmitter.noise_ma} mA; settle {s.settle_s:.0f} s uncompensated, "
        f"compensator on for {s.run_s:.0f} s, metrics over the last {s.window} samples; "
        f"{seed_text}. SA = stem direction reversals of at least {s.stem_threshold} %. "
        "E% = extra energy of the E/P signal (the stiction model's output) over the "
        "no-stiction loop. Stiction models: the published recursions (saturate_to_bound off); "
        "the bound rule (saturate_to_bound on) is reported beside them. "
        f"Run time {elapsed:.1f} s (both rules, {len(seeds)} seeds).\n\n"
    )
    return (
        head
        + "### Var%: |ours - thesis| per table\n\n"
        + var_summary(results, alternative)
        + "\n\n"
        + table_7_9(results)
        + "\n### Var% per cell: default / saturate_to_bound (thesis)\n\n"
        + bound_rule_table(results, alternative)
        + "\n\n## Table 7.10 ranking, Kano model (ours (thesis))\n\n"
        + table_7_10(results, alternative)
        + "\n"
    )


def _recording_metrics(path: Path, window: int) -> dict[str, Any]:
    from plc_runtime.control import metrics as M
    from plc_runtime.control.recorder import read_recording

    rec = read_recording(path)
    good = [i for i, q in enumerate(rec.quality) if q == "good"][-window:]
    if len(good) < 2:
        raise ValueError(f"{path}: fewer than 2 good-quality scans")
    return M.window_metrics(rec.error[good], rec.command[good], rec.stem[good])


def _run_recording(args: argparse.Namespace) -> int:
    from plc_runtime.control import metrics as M

    m = _recording_metrics(args.recording, args.window)
    payload: dict[str, Any] = {
        "recording": str(args.recording),
        "window": args.window,
        "metrics": {k: float(v) for k, v in m.items()},
    }
    if args.reference is not None and args.healthy is not None:
        ref = _recording_metrics(args.reference, args.window)
        healthy = _recording_metrics(args.healthy, args.window)
        payload["table_7_9"] = {
            k: float(v) for k, v in M.thesis_percentages(m, ref, healthy).items()
        }
    lines = [f"{k}: {v:.6g}" for k, v in payload["metrics"].items()]
    lines += [f"{k}: {v:.1f}" for k, v in payload.get("table_7_9", {}).items()]
    _emit(args, payload, "\n".join(lines))
    return 0


def _run_retune_pi(args: argparse.Namespace, settings: StudySettings) -> int:
    scenario = get_scenario(args.scenario)
    if args.robust:
        raise ValueError("--robust tunes a compensator, not the PI (--target pi)")
    if args.compensator != "none":
        raise ValueError("--target pi retunes the PI alone: leave --compensator at none")
    startup_s = prepare_tuning()
    t0 = time.perf_counter()
    res = retune_pi(
        scenario,
        settings,
        population=args.population,
        generations=args.generations,
        seed=args.seed,
        progress=Progress("tune", enabled=None if not args.json else False),
    )
    elapsed = time.perf_counter() - t0
    advice = res.advice
    payload = {
        "retuned_pi": {
            "original": res.original,
            "tuned": res.tuned,
            "ise": res.score,
            "ise_original": res.baseline,
            "history": res.history,
            "evaluations": res.evaluations,
            "elapsed_s": elapsed,
            "startup_s": startup_s,
            "choudhury_advice": advice,
        }
    }
    o, t = res.original, res.tuned
    yes = {True: "yes", False: "no"}
    text = (
        f"DE-retuned PI on {scenario.name} in {elapsed:.1f} s ({res.evaluations} evaluations)\n"
        f"  original: Kc {o['kc']:.3g} %/cm, Ti {o['ti_s']:.3g} s (K_I {o['ki']:.3g}), "
        f"ISE {res.baseline:.4g}\n"
        f"  tuned:    Kc {t['kc']:.3g} %/cm, Ti {t['ti_s']:.3g} s (K_I {t['ki']:.3g}), "
        f"ISE {res.score:.4g}\n"
        "  Choudhury's advice (more proportional, less integral action): "
        f"Kc x{advice['kc_ratio']:.2f} (more P: {yes[advice['more_proportional']]}), "
        f"K_I x{advice['ki_ratio']:.2f} (smaller K_I: {yes[advice['less_integral_gain']]}), "
        f"Ti x{advice['ti_ratio']:.2f} (less I per unit of P: "
        f"{yes[advice['less_integral_relative_to_p']]})\n"
        "best ISE per generation: " + ", ".join(f"{h:.4f}" for h in res.history) + "\n"
    )
    _emit(args, payload, text)
    return 0


def _run_tune(args: argparse.Namespace, settings: StudySettings) -> int:
    if args.target == "pi":
        return _run_retune_pi(args, settings)
    scenario = get_scenario(args.scenario)
    if args.compensator in ("none", "lms_fir"):
        raise ValueError("--tune de takes one of: knocker, dither, cr, backlash_inverse, de_fir")
    if args.robust and not 2 <= args.robust <= 1000:
        raise ValueError(f"--robust must be 2..1000 rigs, got {args.robust}")
    # scipy's import and the loop kernel's loading (numba, from its cache) are paid once per
    # process, before the clock starts: elapsed_s is the tuning, as the bench times it
    startup_s = prepare_tuning()
    t0 = time.perf_counter()
    res = tune(
        scenario,
        args.compensator,
        settings,
        population=args.population,
        generations=args.generations,
        fir_bound=args.fir_bound,
        seed=args.seed,
        progress=Progress("tune", enabled=None if not args.json else False),
        robust=args.robust,
    )
    elapsed = time.perf_counter() - t0
    results = compare(
        [scenario], [(args.compensator, [res.params])], settings, keep_traces=args.plot is not None
    )
    r = results[0]
    if args.plot is not None and r.traces is not None:
        plot_run(
            r.traces,
            args.plot,
            f"{scenario.name}: DE-tuned {LABELS[r.compensator]}",
            switch_s=settings.settle_s,
            last_s=settings.run_s + 600.0,
        )
    payload = {
        "tuned": {
            "params": res.params,
            "ise": res.score if res.objective == "ise" else None,
            "score": res.score,
            "objective": res.objective,
            "robust_rigs": args.robust,
            "history": res.history,
            "evaluations": res.evaluations,
            "elapsed_s": elapsed,
            "startup_s": startup_s,
        },
        "result": _result_json(r, settings),
    }
    text = (
        f"DE-tuned {args.compensator} on {scenario.name} in {elapsed:.2f} s "
        f"({res.evaluations} evaluations; {startup_s:.2f} s loading scipy and the kernel "
        f"before): {res.params}\nbest {res.objective} per generation: "
        + ", ".join(f"{h:.4f}" for h in res.history)
        + "\n"
        + metrics_table(results)
    )
    _emit(args, payload, text)
    return 0
