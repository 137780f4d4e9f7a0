"""``rwp-twin bench identify``: the joint fit of measured logs against a solve_ivp baseline.

In one run: the full identification (reading excluded; derivatives, equation
error, output error, standard errors, current lag) of every log in ``--data``
(median of repeats, after one warm-up that loads the compiled simulator);
then the cost of one simulation of the whole set as the fit simulates it
(thinned to 1 kHz), compiled (median of many)
and with scipy ``solve_ivp`` (RK45, rtol 1e-6, atol 1e-8 (what a user would
write), the current interpolated linearly; median of
``--baseline-simulations``). The baseline fit would need the same number of
simulations as the compiled one, so its time is that count times its measured
cost; ``--baseline-full`` runs the baseline fit to the end instead (minutes),
with the same model, residuals, start and optimiser. ``--cross-validate`` also
times the leave-one-log-out refits and predictions of ``identify --cross-validate``
(:func:`rwp_twin.identify.crossval.cross_validate`, once) and reports them with the
median full fit: what the command spends beyond reading. Figures only.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rwp_twin.bench.timing import median, time_repeats
from rwp_twin.commands import options
from rwp_twin.commands.common import write_json

if TYPE_CHECKING:
    from rwp_twin.identify.fit import FitResult, Prepared, Simulator

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "tests" / "data" / "rig-2018"
"""The authors' five logs as the project keeps them."""


def register(targets: argparse._SubParsersAction) -> None:
    """Add the ``identify`` bench target."""
    parser = targets.add_parser(
        "identify", help="identification of measured logs against a solve_ivp baseline"
    )
    parser.add_argument("--data", nargs="+", default=[str(DEFAULT_DATA)], metavar="FILE|DIR",
                        help="logs to identify jointly (default: the authors' five logs)")
    options.add_repeats(parser, 3, "repeats of the full fit (3)")
    parser.add_argument("--baseline-simulations", type=int, default=3, metavar="N",
                        help="solve_ivp simulations of the whole set to time (3)")
    parser.add_argument("--baseline-full", action="store_true",
                        help="also run the whole solve_ivp fit (minutes)")
    parser.add_argument("--cross-validate", action="store_true",
                        help="also time identify --cross-validate's refits (one per log)")
    options.add_json(parser, help="also write the figures as JSON")
    parser.set_defaults(func=run)


def solve_ivp_simulator(prepared: Prepared, p: np.ndarray) -> np.ndarray:
    """What a user would write: scipy's adaptive RK45 on the same equations."""
    from scipy.integrate import solve_ivp

    from rwp_twin.identify import model

    log = prepared.log
    work = model.work_vector(p)  # once, as the compiled simulator does

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return model.derivative_work(work, prepared.kind, x,
                                     float(np.interp(t, log.t, log.current)))

    solution = solve_ivp(rhs, (log.t[0], log.t[-1]), prepared.x0, t_eval=log.t,
                         rtol=1e-6, atol=1e-8)
    if solution.y.shape[1] != len(log.t):
        return np.full((len(log.t), 4), np.nan)
    return solution.y.T


def _constants(result: FitResult) -> dict[str, float]:
    return result.lumped.as_dict()


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    # scipy's optimiser and signal modules take seconds to import on a loaded machine:
    # only this target pays for them, not every start of the command line.
    from rwp_twin.identify.fit import FIT_STEP, Prepared, compiled_simulator, fit
    from rwp_twin.identify.logs import read_logs
    from rwp_twin.identify.physical import lumped_of
    from rwp_twin.params import rig

    options.check_counts(args, "baseline_simulations")
    logs = read_logs(args.data)
    prior = lumped_of(rig())
    start = time.perf_counter()
    result = fit(logs, prior)
    warm_up = time.perf_counter() - start
    full = time_repeats(lambda: fit(logs, prior), args.repeats)
    prepared = [Prepared.of(log, FIT_STEP) for log in logs]  # what the fit simulates
    p = result.lumped.vector()

    def simulate_set(simulator: Simulator) -> list[np.ndarray]:
        return [simulator(item, p) for item in prepared]

    compiled = median(time_repeats(lambda: simulate_set(compiled_simulator), 20))
    baseline = median(time_repeats(lambda: simulate_set(solve_ivp_simulator),
                                   args.baseline_simulations))
    agreement = max(float(np.max(np.abs(a[:, [0, 2]] - b[:, [0, 2]]))) for a, b in zip(
        simulate_set(compiled_simulator), simulate_set(solve_ivp_simulator), strict=True))
    figures: dict[str, Any] = {
        "logs": [log.file for log in logs],
        "samples": int(sum(len(log.t) for log in logs)),
        "warm_up_s": warm_up,
        "full_fit_s": full,
        "full_fit_median_s": median(full),
        "full_fit_simulations": result.evaluations,
        "lumped": _constants(result),
        "simulation_compiled_s": compiled,
        "simulation_solve_ivp_s": baseline,
        "ratio_per_simulation": baseline / compiled,
        "baseline_fit_projected_s": baseline * result.evaluations,
        "ratio": baseline * result.evaluations / median(full),
        "simulations_largest_difference_rad": agreement,
    }
    print(f"rwp-twin bench identify: {len(logs)} logs, {figures['samples']} samples")
    print(f"  full joint fit: median {median(full):.2f} s of {args.repeats} "
          f"(warm-up {warm_up:.2f} s, {result.evaluations} simulations of the set)")
    print(f"  one simulation of the set: compiled {compiled * 1e3:.1f} ms, solve_ivp "
          f"{baseline:.2f} s ({figures['ratio_per_simulation']:.0f}×; the two agree to "
          f"{agreement:.1e} rad)")
    print(f"  solve_ivp fit of {result.evaluations} simulations: "
          f"{figures['baseline_fit_projected_s']:.0f} s, {figures['ratio']:.0f}× the full fit")
    if args.cross_validate:
        from rwp_twin.identify.crossval import cross_validate

        start = time.perf_counter()
        rows = cross_validate(logs, prior, full=result.lumped)
        figures["cross_validation_s"] = time.perf_counter() - start
        figures["cross_validation_status"] = [row["status"] for row in rows]
        figures["identify_cross_validate_s"] = median(full) + figures["cross_validation_s"]
        print(f"  cross-validation: {len(rows)} refits and predictions "
              f"{figures['cross_validation_s']:.2f} s; with the full fit "
              f"{figures['identify_cross_validate_s']:.2f} s (reading excluded)")
        if len(logs) > 1:
            # What `identify --cross-validate` runs by default (--model auto): every candidate
            # structure fitted and cross-validated; the chosen one's rows are the table.
            from rwp_twin.identify.choose import choose

            start, cpu = time.perf_counter(), time.process_time()
            chosen, candidates = choose(logs, prior, {})
            figures["model_auto_s"] = time.perf_counter() - start
            figures["model_auto_cpu_s"] = time.process_time() - cpu
            figures["model_auto_chosen"] = chosen.structure.name
            figures["model_auto_candidates_s"] = {c.structure.name: c.seconds
                                                  for c in candidates}
            print(f"  --model auto: {len(candidates)} structures fitted and cross-validated "
                  f"in {figures['model_auto_s']:.2f} s ({figures['model_auto_cpu_s']:.2f} s "
                  f"of CPU), chose {chosen.structure.name}: "
                  + ", ".join(f"{c.structure.name} {c.seconds:.1f} s" for c in candidates))
    if args.baseline_full:
        start = time.perf_counter()
        slow = fit(logs, prior, simulator=solve_ivp_simulator)
        figures["baseline_fit_s"] = time.perf_counter() - start
        figures["baseline_fit_simulations"] = slow.evaluations
        figures["baseline_lumped"] = _constants(slow)
        figures["ratio"] = figures["baseline_fit_s"] / median(full)
        print(f"  solve_ivp fit run to the end: {figures['baseline_fit_s']:.0f} s "
              f"({slow.evaluations} simulations), {figures['ratio']:.0f}× the full fit")
    if args.json is not None:
        write_json(args.json, figures)
    return 0
