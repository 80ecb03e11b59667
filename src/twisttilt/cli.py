"""Command line: ``twisttilt fly …``, ``twisttilt sysid …`` and friends. Parsing and printing only."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from twisttilt.commands import (
    DEFAULT_SCENARIO,
    charge_section,
    list_scenarios,
    new_run_dir,
    run_fly,
    summary_table,
    sysid_fit,
    sysid_fit_summary,
    sysid_synth,
)
from twisttilt.control.schemes import Scheme
from twisttilt.experiments import run_compare, run_experiments
from twisttilt.sim.backends import Fidelity
from twisttilt.sim.effects import Effects


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line (plus the usage) and exits with 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"twisttilt: error: {message}\n")


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    v = _non_negative_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _noise_scale(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number ≥ 0, got {text!r}") from None
    if not (v >= 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number ≥ 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="twisttilt", description="Simulate and control the twist-tilt quadcopter.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fly = sub.add_parser("fly", help="fly a scenario and write log, metrics and plots")
    fly.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in name or a .toml file")
    fly.add_argument("--controller", default="12-input", choices=[s.value for s in Scheme])
    fly.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    fly.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    fly.add_argument("--seed", type=_non_negative_int, default=0)
    fly.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")
    fly.add_argument("--off", default="", metavar="EFFECT,...",
                     help=f"multibody effects to switch off, comma-separated: {', '.join(Effects.names())}")
    fly.add_argument("--on", default="", metavar="EFFECT,...",
                     help="multibody effects to switch on (battery and ideal_actuators are off by default)")

    cmp = sub.add_parser("compare", help="fly both schemes on one scenario and write report.html / report.md")
    cmp.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in name or a .toml file")
    cmp.add_argument("--seeds", type=_positive_int, default=1, help="noise seeds per scheme (mean ± std)")
    cmp.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    cmp.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    cmp.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")

    exp = sub.add_parser("experiments", help="run the chapter 6 set for both schemes; one report with an index")
    exp.add_argument("--seeds", type=_positive_int, default=1)
    exp.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    exp.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    exp.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")

    sub.add_parser("scenarios", help="list the built-in scenarios")

    sysid = sub.add_parser("sysid", help="system identification from bench data (section 4.2)")
    ssub = sysid.add_subparsers(dest="sysid_command", required=True, parser_class=_Parser)
    syn = ssub.add_parser("synth", help="write a synthetic bench set from a known true vehicle (truth.toml)")
    syn.add_argument("--out", type=Path, required=True, help="folder for truth.toml and the bench CSV files")
    syn.add_argument("--seed", type=_non_negative_int, default=0)
    syn.add_argument("--noise", type=_noise_scale, default=1.0, help="multiplies every noise level (default 1)")
    syn.add_argument("--vehicle", default="twist-tilt-quad", help="base of the truth: built-in name or a .toml file")
    fit = ssub.add_parser("fit", help="fit a bench folder and write a vehicle file with provenance")
    fit.add_argument("bench_dir", type=Path, help="folder of bench CSV files (see README, System identification)")
    fit.add_argument("--out", type=Path, required=True, help="vehicle file to write")
    fit.add_argument("--base", default="twist-tilt-quad", help="vehicle whose other values are kept: name or .toml")
    fit.add_argument("--report", type=Path, default=None, help="folder for sysid.json/md and the validation report")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "scenarios":
            for name, description in list_scenarios():
                print(f"{name:<16} {description}")
            return 0
        if args.command == "sysid":
            if args.sysid_command == "synth":
                r = sysid_synth(out=args.out, seed=args.seed, noise_scale=args.noise, vehicle=args.vehicle)
                print(f"wrote {r.truth_path} and {len(r.files)} bench files to {r.out_dir}/")
                return 0
            outcome = sysid_fit(bench_dir=args.bench_dir, out=args.out, base=args.base, report=args.report)
            print(sysid_fit_summary(outcome))
            return 0
        if args.command == "compare":
            out = args.out or new_run_dir(Path("runs"), args.scenario, "compare")
            c = run_compare(scenario=args.scenario, seeds=args.seeds, out=out, fidelity=args.fidelity,
                            vehicle=args.vehicle, progress=True, charge=charge_section)
            print(f"{c.n_runs} runs, {'all completed' if c.completed else f'{c.failures} FAILED'}")
            print(f"wrote {c.html_path} and {c.md_path}")
            return 0 if c.completed else 1
        if args.command == "experiments":
            out = args.out or new_run_dir(Path("runs"), "experiments", args.fidelity)
            e = run_experiments(out=out, fidelity=args.fidelity, seeds=args.seeds, vehicle=args.vehicle,
                                progress=True, charge=charge_section)
            print(f"{len(e.reports)} scenario reports; index: {e.index_html}")
            return 0 if e.completed else 1
        outcome = run_fly(
            scenario=args.scenario, controller=args.controller, fidelity=args.fidelity, seed=args.seed,
            out=args.out, vehicle=args.vehicle, effects_off=tuple(e for e in args.off.split(",") if e),
            effects_on=tuple(e for e in args.on.split(",") if e),
        )
    except ValueError as e:  # every input error of twisttilt is a ValueError with a full sentence
        print(f"twisttilt: error: {e}", file=sys.stderr)
        return 2
    m = outcome.metrics
    sim_s = float(outcome.result.log.columns["time_s"][-1]) if len(outcome.result.log) else 0.0
    status = "completed" if m["completed"] else f"FAILED: {m['failure']}"
    print(f"{m['scenario']} | {m['controller']} | {m['fidelity']} model | {status}")
    print(summary_table(m))
    rtf = sim_s / max(outcome.wall_s, 1e-9)
    print(f"simulated {sim_s:.1f} s in {outcome.wall_s:.2f} s wall ({rtf:.0f}× real time)")
    print(f"wrote {outcome.out_dir}/")
    return 0 if m["completed"] else 1


if __name__ == "__main__":
    sys.exit(main())
