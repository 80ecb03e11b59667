"""Command line: ``twisttilt fly``, ``compare``, ``experiments``, ``sweep``, ``tune``, ``margins``, ``sysid``,
``scenarios``, ``run``, ``sim-vehicle``.

Parsing and printing only. Building the parser imports no physics engine, plotting, study or table library
(``twisttilt --help`` answers at once); each command imports what it needs when it runs.

Exit codes (:data:`EXIT_CODES`): bad input — an unknown option or name, an invalid file or value, i.e. any
:class:`~twisttilt.errors.InputError` — is one line on stderr and exit 2; any other exception is a defect of
twisttilt: exit 3, the traceback written to a log file whose path is printed.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from twisttilt.app import DEFAULT_SCENARIO
from twisttilt.errors import InputError, Interrupted
from twisttilt.models import INTEGRATORS, Fidelity
from twisttilt.models.effects import Effects
from twisttilt.studies import DEFAULT_TUNE_DURATION_S, DEFAULT_TUNE_SCENARIO, DEFAULT_TUNE_SEEDS
from twisttilt.vehicle.variations import PARAMETERS

ALLOCATORS = ("pinv", "qp")
"""The values of :data:`twisttilt.control.schemes.ALLOCATORS` (tests/integration/test_tracking.py checks that they
agree), named here for the reason :data:`SCHEMES` is."""

EXIT_OK, EXIT_RUN_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = {
    EXIT_OK: "done (sweep, tune: whatever their runs did; failed runs are in their tables)",
    EXIT_RUN_FAILED: "fly, compare, experiments: a run failed (lost tracking, diverged, touched the enclosure ...); "
                     "everything it logged is written",
    EXIT_BAD_INPUT: "bad input: unknown option or name, invalid file or value (one line on stderr, nothing written)",
    EXIT_INTERNAL: "internal error, a bug in twisttilt: the traceback is written to a log file, please report it",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C, SIGTERM): what had finished is saved (sweep: --resume DIR finishes it)",
}
"""The command line's exit codes and what each means (shown in ``twisttilt --help``)."""

SCHEMES = ("12-input", "6-input")
"""The values of :class:`twisttilt.control.schemes.Scheme` (tests/integration/test_cli.py checks that they agree): named
here because importing the control package loads numba (through the kinematics kernels), which ``--help``
must not wait for."""


class _HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Help that ends each option with its default, ``(default: …)``, unless the help already names it or there is
    none to name (a flag, an option whose absence means something the help says)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, False, [], "", argparse.SUPPRESS) or action.required:
            return text
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line and exits with :data:`EXIT_BAD_INPUT`; every parser's help
    shows the defaults (:class:`_HelpFormatter`)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        # An option without help text still shows its default (argparse prints nothing for an empty help).
        if not kwargs.get("help") and kwargs.get("default") not in (None, False, [], "") and args[0].startswith("-"):
            kwargs["help"] = "(default: %(default)s)"
        return super().add_argument(*args, **kwargs)

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_BAD_INPUT, f"twisttilt: error: {message}\n")


class _VersionAction(argparse.Action):
    """``--version``: the installed package's version (looked up only when asked: ``--help`` stays fast)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        import twisttilt

        print(f"twisttilt {twisttilt.__version__}")
        parser.exit(0)


_compile_notice_registered = False


def announce_kernel_compilation() -> None:
    """Print one line on stderr the first time numba compiles a kernel in this process.

    The kernels (:mod:`twisttilt.kernels`) are compiled once after an install or a change of their source and
    cached in ``__pycache__``; a warm cache loads them silently. numba emits its ``numba:compile`` event only for a
    real compilation (not for a cache load), so the line appears exactly when the wait does.
    """
    global _compile_notice_registered
    if _compile_notice_registered:
        return
    from numba.core import event

    class _Notice(event.Listener):
        said = False

        def on_start(self, ev):
            if not self.said:
                self.said = True
                from tqdm import tqdm  # above an open progress bar, which is redrawn below the line

                tqdm.write("twisttilt: compiling the simulation kernels (once after an install or an update, "
                           "~30 s) ...", file=sys.stderr)

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Notice())
    _compile_notice_registered = True


def _non_negative_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def _int_in(lo: int, hi: int, what: str):
    """Return an argparse type: an integer in [lo, hi] (``what`` says why the bound: a count beyond it would run
    for days or exhaust memory before saying anything)."""

    def bounded_int(text: str) -> int:
        v = _non_negative_int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected an integer from {lo} to {hi:,} ({what}), got {text!r}")
        return v

    return bounded_int


MAX_SEEDS = 1000
MAX_RUNS = 1_000_000
MAX_TRIALS = 100_000
SEED_LIMIT = 2**63 - 1
_SEED = _int_in(0, SEED_LIMIT, "a 63-bit seed")
_SEEDS = _int_in(1, MAX_SEEDS, "runs per scheme or scenario")
_TRIALS = _int_in(1, MAX_TRIALS, "trials of one study")
_WORKERS = _int_in(0, 1024, "local processes")
_PRIORITY = _int_in(1, 99, "SCHED_FIFO priorities")


def _finite_float(text: str, *, positive: bool) -> float:
    what = "a finite number > 0" if positive else "a finite number ≥ 0"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (v < float("inf") and (v > 0 if positive else v >= 0)):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return v


def _non_negative_float(text: str) -> float:
    return _finite_float(text, positive=False)


def _positive_float(text: str) -> float:
    return _finite_float(text, positive=True)


def _add_study_options(p: argparse.ArgumentParser) -> None:
    """Options that sweeps and tuning share: where the runs go and which engine flies them."""
    p.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    p.add_argument("--seed", type=_SEED, default=0, help="root seed (numpy SeedSequence)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address (e.g. tcp://host:8786); default: a local cluster")
    p.add_argument("--workers", type=_WORKERS, default=2,
                   help="local cluster worker processes (default 2; 0 runs serially in this process)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")


def build_parser() -> argparse.ArgumentParser:
    epilog = "exit codes:\n" + "\n".join(f"  {code}  {meaning}" for code, meaning in EXIT_CODES.items())
    parser = _Parser(prog="twisttilt", description="Simulate and control the twist-tilt quadcopter.", epilog=epilog)
    parser.add_argument("--version", action=_VersionAction, help="print the package version and exit")
    parser.add_argument("--strict", action="store_true",
                        help="refuse an implausible vehicle (overlapping rotors, unit slips, no hover thrust) instead "
                             "of warning about it")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fly = sub.add_parser("fly", help="fly a scenario and write log, metrics and plots")
    fly.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in name or a .toml file")
    fly.add_argument("--controller", default="12-input", choices=SCHEMES)
    fly.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    fly.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    fly.add_argument("--seed", type=_SEED, default=0)
    fly.add_argument("--allocator", default="pinv", choices=ALLOCATORS,
                     help="wrench mapper: pinv (W⁺U, eq. 5.11) or qp (joint-aware constrained, daqp; "
                          "the 6-input scheme hands over to it past 65° of thrust tilt)")
    fly.add_argument("--integrator", default="RK4", choices=INTEGRATORS,
                     help="multibody: MuJoCo integrator (RK4, validated; implicitfast: faster; "
                          "see docs/performance.md)")
    fly.add_argument("--out", type=Path, default=None,
                     help="output folder, new or empty (default: a new one under runs/)")
    fly.add_argument("--overwrite", action="store_true", help="replace an existing --out folder whole")
    fly.add_argument("--off", default="", metavar="EFFECT,...",
                     help=f"multibody effects to switch off, comma-separated: {', '.join(Effects.names())}")
    fly.add_argument("--on", default="", metavar="EFFECT,...",
                     help="multibody effects to switch on (battery and ideal_actuators are off by default)")
    fly.add_argument("--hardware", default=None, choices=("ideal", "dissertation-2022"),
                     help="multibody: the hardware flaws of section 6.7 off (ideal) or on (dissertation-2022) before "
                          "--off/--on; default: the vehicle file's hardware key")
    fly.add_argument("--gains", default=None, metavar="NAME|FILE",
                     help="gain preset (default, dissertation = Table 5.1) or gain file (twisttilt tune writes one); "
                          "default: default")
    fly.add_argument("--no-supply-compensation", action="store_true",
                     help="multibody: the ESC map at its nominal voltage, as the dissertation's vehicle "
                          "(default: divided by the measured supply voltage, section 6.7)")

    cmp = sub.add_parser("compare", help="fly both schemes on one scenario and write report.html / report.md")
    cmp.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in name or a .toml file")
    cmp.add_argument("--seeds", type=_SEEDS, default=3,
                     help="noise seeds per scheme: mean ± std and a Δ-against-spread verdict (default 3; 1 allowed)")
    cmp.add_argument("--allocators", default="pinv", metavar="A,...",
                     help="wrench mappers flown side by side: pinv, qp or pinv,qp (default pinv)")
    cmp.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    cmp.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    cmp.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")
    cmp.add_argument("--overwrite", action="store_true", help="replace an existing --out folder whole")
    cmp.add_argument("--gains", default=None, metavar="NAME",
                     help="gain preset for both schemes (default, dissertation = Table 5.1); default: default")
    cmp.add_argument("--gains-12", type=Path, default=None, metavar="FILE", help="gain file for the 12-input scheme")
    cmp.add_argument("--gains-6", type=Path, default=None, metavar="FILE", help="gain file for the 6-input scheme")
    cmp.add_argument("--tuned", type=Path, default=None, metavar="DIR",
                     help="folder with 12-input.toml and 6-input.toml (tune --out DIR): each scheme at its own best")

    swp = sub.add_parser("sweep", help="Monte Carlo: K runs of randomised vehicles on Dask; runs.parquet and plots")
    swp.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in name or a .toml file")
    swp.add_argument("--runs", type=_int_in(1, MAX_RUNS, "runs of one sweep"), default=None,
                     help="number of randomised runs K (required)")
    swp.add_argument("--resume", type=Path, default=None, metavar="DIR",
                     help="finish the interrupted sweep in DIR (its runs.sqlite holds the definition; only the "
                          "missing runs fly, --scheduler/--workers apply)")
    swp.add_argument("--vary", action="append", default=[], metavar="SPEC",
                     help="NAME=±X%% or NAME=±X UNIT, repeatable (e.g. mass=±5%%, com_x=±5mm, supply_V=±1V); "
                          f"names: {', '.join(PARAMETERS)}")
    swp.add_argument("--controller", default="12-input", choices=SCHEMES)
    swp.add_argument("--integrator", default="RK4", choices=INTEGRATORS,
                     help="multibody: MuJoCo integrator (implicitfast: each run about 1.8× faster; "
                          "see docs/performance.md)")
    swp.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    swp.add_argument("--gains", default=None, metavar="NAME|FILE",
                     help="gain preset (default, dissertation = Table 5.1) or gain file; default: default")
    swp.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                     help="fly only the first S seconds of the scenario")
    _add_study_options(swp)

    tun = sub.add_parser("tune", help="tune a scheme's gains with Optuna; writes <controller>.toml")
    tun.add_argument("--controller", required=True, choices=SCHEMES)
    tun.add_argument("--scenario", default=DEFAULT_TUNE_SCENARIO, help="built-in name or a .toml file")
    tun.add_argument("--trials", type=_TRIALS, default=30)
    tun.add_argument("--seeds", type=_SEEDS, default=DEFAULT_TUNE_SEEDS, help="noise seeds per trial")
    tun.add_argument("--duration", type=_positive_float, default=DEFAULT_TUNE_DURATION_S, metavar="S",
                     help=f"fly the first S seconds of the scenario (default {DEFAULT_TUNE_DURATION_S:g})")
    tun.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    tun.add_argument("--batch", type=_int_in(1, 10_000, "trials flown together"), default=4,
                     help="trials asked and flown together")
    tun.add_argument("--resume", type=Path, default=None, metavar="DIR",
                     help="finish the interrupted tune of --controller in DIR (its <controller>-trials.sqlite and "
                          "study journal hold the definition; --scheduler/--workers apply)")
    tun.add_argument("--gains", default=None, metavar="NAME|FILE",
                     help="base gains the search is centred on and trial 0 flies (a preset: default, dissertation, "
                          "or a gain file); default: Table 5.1")
    _add_study_options(tun)

    exp = sub.add_parser("experiments", help="run the chapter 6 set for both schemes; one report with an index")
    exp.add_argument("--seeds", type=_SEEDS, default=1)
    exp.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    exp.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    exp.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")
    exp.add_argument("--overwrite", action="store_true", help="replace an existing --out folder whole")
    exp.add_argument("--gains", default="dissertation", metavar="NAME",
                     help="gain preset both schemes fly: dissertation (Table 5.1, chapter 6) or default; "
                          "default: dissertation")

    sub.add_parser("scenarios", help="list the built-in scenarios")

    rea = sub.add_parser("realism",
                         help="chapter 6's oscillation table: ideal vs dissertation-2022 hardware (issue 17)")
    rea.add_argument("--seeds", type=_SEEDS, default=1, help="seeds per scenario, flown as one batch")
    rea.add_argument("--scheme", default=None, choices=SCHEMES, help="one scheme (default: both)")
    rea.add_argument("--ablate", action="store_true", help="add a column per hardware effect switched off (slow)")
    rea.add_argument("--integrator", default="RK4", choices=INTEGRATORS,
                     help="MuJoCo integrator (implicitfast: about 3× faster)")
    rea.add_argument("--hardware-file", type=Path, default=None,
                     help="a hardware .toml (e.g. twisttilt calibrate's hardware-fitted.toml) for the hardware columns")
    rea.add_argument("--gains", default="dissertation", choices=("dissertation", "default"),
                     help="controller flown: dissertation (Table 5.1, as the hardware flew) or default (issue 13's); "
                          "default: dissertation")

    cal = sub.add_parser("calibrate", help="fit the hardware effects' uncertain parameters to chapter 6 (Optuna, Dask)")
    cal.add_argument("--trials", type=_TRIALS, default=8)
    cal.add_argument("--seed", type=_SEED, default=0, help="sampler and flight seed")
    cal.add_argument("--controller", default=None, choices=SCHEMES, help="fit one scheme (default: both)")
    cal.add_argument("--fit", default="single-axis", choices=("single-axis", "all"),
                     help="single-axis: fit hover/roll/pitch/yaw, then predict rpy (the held-out check); "
                          "all: fit every row; default: single-axis")
    cal.add_argument("--gains", default="dissertation", choices=("dissertation", "default"),
                     help="controller flown: dissertation (Table 5.1, as the hardware flew) or default (issue 13's); "
                          "default: dissertation")
    cal.add_argument("--workers", type=_WORKERS, default=2, help="local Dask workers (0: serial)")
    cal.add_argument("--scheduler", default=None, help="Dask scheduler address (default: a local cluster)")
    cal.add_argument("--integrator", default="implicitfast", choices=INTEGRATORS)
    cal.add_argument("--out", type=Path, default=Path("runs/calibrate"), help="output folder")
    cal.add_argument("--start", type=Path, action="append", default=[], metavar="HARDWARE_FILE",
                     help="also fly this hardware file's values as an early trial (a warm start; repeatable)")

    run = sub.add_parser("run", help="fly a scenario in real time (simulator paced to wall time, or a vehicle link)")
    run.add_argument("--scenario", default="hover", help="built-in name or a .toml file")
    run.add_argument("--controller", default="12-input", choices=SCHEMES)
    run.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity],
                     help="the simulator flown in process (without --link)")
    run.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    run.add_argument("--seed", type=_SEED, default=0)
    run.add_argument("--gains", default=None, metavar="NAME|FILE",
                     help="gain preset (default, dissertation) or gain file; default: the scheme's default preset")
    run.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                     help="fly S seconds (default: the scenario's length; past its end the last pose is held)")
    run.add_argument("--link", default=None, metavar="HOST:PORT",
                     help="fly the vehicle at this UDP address (twisttilt sim-vehicle) instead of the simulator")
    run.add_argument("--mavlink", default=None, metavar="HOST:PORT",
                     help="serve a MAVLink 2 vehicle endpoint there (e.g. 127.0.0.1:14551); the reference then comes "
                          "from it (arm, takeoff, offboard set-points, land) and --scenario is only the world")
    run.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                     help="MAVLink 2 signing: a file (chmod 600) with the 32-byte key as 64 hex digits; unsigned or "
                          "badly signed messages are refused and counted")
    run.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                     help="address of the vehicle link's socket (default 127.0.0.1: this host only; another warns)")
    run.add_argument("--mocap", default=None, metavar="HOST:PORT",
                     help="take the pose from MAVLink ODOMETRY / ATT_POS_MOCAP received there (a motion-capture "
                          "bridge) instead of the vehicle's own sensors")
    run.add_argument("--failsafes", default=None, metavar="NAME|FILE",
                     help="the MAVLink endpoint's failsafe bounds: lab (the enclosure; default), open-sim (the "
                          "simulator's open scenarios) or a .toml file")
    run.add_argument("--out", type=Path, default=None, help="output folder (default: a new one under runs/)")
    run.add_argument("--priority", type=_PRIORITY, default=None, metavar="N",
                     help="run under SCHED_FIFO at priority N (1-99; needs CAP_SYS_NICE): ms less jitter under load")

    simv = sub.add_parser("sim-vehicle", help="a simulated vehicle on UDP, paced to wall time, for twisttilt run")
    simv.add_argument("--scenario", default="hover", help="the world: initial pose, platform, disturbances")
    simv.add_argument("--fidelity", default="multibody", choices=[f.value for f in Fidelity])
    simv.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    simv.add_argument("--seed", type=_SEED, default=0, help="the sensor noise stream")
    simv.add_argument("--bind", "--host", dest="host", default="127.0.0.1", metavar="ADDR",
                      help="address to listen on (default 127.0.0.1: this host only; another warns)")
    simv.add_argument("--port", type=_int_in(0, 65535, "UDP ports"), default=14600, help="UDP port (0: any free one)")
    simv.add_argument("--stats", type=Path, default=None, metavar="FILE", help="write its statistics (JSON) here")
    simv.add_argument("--priority", type=_PRIORITY, default=None, metavar="N",
                      help="run under SCHED_FIFO at priority N (1-99; needs CAP_SYS_NICE)")
    simv.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                      help="serve S seconds (default: the scenario's length)")
    simv.add_argument("--pose-outage", default="", metavar="START+LENGTH,...",
                      help="fault injection: send no pose samples from START for LENGTH seconds (e.g. 12+0.2)")

    mar = sub.add_parser("margins", help="loop analysis about hover: margins, crossover, closed-loop poles per axis")
    mar.add_argument("--controller", default="both", choices=[*SCHEMES, "both"])
    mar.add_argument("--gains", default=None, metavar="NAME|FILE",
                     help="gain preset, each scheme its own (default, dissertation = Table 5.1), or a gain file for "
                          "every scheme; default: default")
    mar.add_argument("--vehicle", default="twist-tilt-quad", help="built-in name or a .toml file")
    mar.add_argument("--out", type=Path, default=None,
                     help="folder for margins.json and loops.png (default: print only)")

    sysid = sub.add_parser("sysid", help="system identification from bench data (section 4.2)")
    ssub = sysid.add_subparsers(dest="sysid_command", required=True, parser_class=_Parser)
    syn = ssub.add_parser("synth", help="write a synthetic bench set from a known true vehicle (truth.toml)")
    syn.add_argument("--out", type=Path, required=True, help="folder for truth.toml and the bench CSV files")
    syn.add_argument("--seed", type=_SEED, default=0)
    syn.add_argument("--noise", type=_non_negative_float, default=1.0, help="multiplies every noise level (default 1)")
    syn.add_argument("--vehicle", default="twist-tilt-quad", help="base of the truth: built-in name or a .toml file")
    fit = ssub.add_parser("fit", help="fit a bench folder and write a vehicle file with provenance")
    fit.add_argument("bench_dir", type=Path, help="folder of bench CSV files (see docs/formats/bench.md)")
    fit.add_argument("--out", type=Path, required=True, help="vehicle file to write")
    fit.add_argument("--base", default="twist-tilt-quad", help="vehicle whose other values are kept: name or .toml")
    fit.add_argument("--report", type=Path, default=None, help="folder for sysid.json/md and the validation report")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``) and return its exit code (:data:`EXIT_CODES`).

    Bad arguments exit 2 from argparse; an :class:`~twisttilt.errors.InputError` while running is printed as one
    line and returns 2; any other exception is an internal error: returns 3 after writing its traceback to a log
    file (:func:`report_internal_error`).
    """
    args = build_parser().parse_args(argv)
    command = " ".join(["twisttilt", *(argv if argv is not None else sys.argv[1:])])
    # Library warnings (NumPy overflow in a diverging run, matplotlib) are held back and summed up in one line,
    # so that bad input stays one line on stderr and a run's output is not buried.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = _main(args, command)
    if caught and code != EXIT_BAD_INPUT:
        first = caught[0]
        print(f"twisttilt: note: {len(caught)} warning{'s' if len(caught) != 1 else ''} while running (first: "
              f"{first.category.__name__}: {str(first.message).splitlines()[0] if str(first.message) else ''})",
              file=sys.stderr)
    return code


def _main(args: argparse.Namespace, command: str) -> int:
    """Run the command and map its exceptions to the exit codes (:func:`main`)."""
    try:
        return _run(args, command)
    except InputError as e:  # every reader's error: one full sentence naming the file, key or option
        print(f"twisttilt: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Interrupted as e:  # stopped by the user after saving what had finished
        print(f"twisttilt: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("twisttilt: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # anything else is a defect of twisttilt, not of the user's input
        print(report_internal_error(e, command), file=sys.stderr)
        return EXIT_INTERNAL


def report_internal_error(exc: BaseException, command: str) -> str:
    """Write ``exc``'s traceback (and the command line) to a new log file in the temp folder; return the one line
    to print: what failed, where the traceback is, and a request to report it. Falls back to the traceback itself
    when no log file can be written."""
    import tempfile
    import traceback

    from twisttilt import __version__

    text = f"{command}\ntwisttilt {__version__}, Python {sys.version.split()[0]}\n\n" + "".join(
        traceback.format_exception(exc))
    what = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}".rstrip(": ")
    try:
        with tempfile.NamedTemporaryFile("w", prefix="twisttilt-error-", suffix=".log", delete=False) as f:
            f.write(text)
    except OSError:
        return f"{text}twisttilt: internal error ({what}); this is a bug in twisttilt, please report it"
    return (f"twisttilt: internal error ({what}); this is a bug in twisttilt, please report it with the traceback "
            f"in {f.name}")


def _check_plausible(name_or_path: str, *, strict: bool) -> None:
    """Print each plausibility finding of the vehicle as one warning line on stderr; with ``strict`` refuse it."""
    from twisttilt.vehicle import load_vehicle
    from twisttilt.vehicle.plausibility import plausibility_findings

    vehicle = load_vehicle(name_or_path)
    findings = plausibility_findings(vehicle)
    if findings and strict:
        raise InputError(f"{vehicle.source}: {findings[0].message} (--strict refuses implausible vehicles)")
    for f in findings:
        print(f"twisttilt: warning: {vehicle.source}: {f.message}", file=sys.stderr)


def _check_fit(vehicle_path: Path, *, base: str) -> None:
    """Print a warning line on stderr for each fitted parameter far from the base vehicle's (a unit slip)."""
    from twisttilt.vehicle import load_vehicle
    from twisttilt.vehicle.plausibility import fit_findings

    for f in fit_findings(load_vehicle(vehicle_path), load_vehicle(base)):
        print(f"twisttilt: warning: {vehicle_path}: {f.message}", file=sys.stderr)


def _run(args: argparse.Namespace, command: str) -> int:
    """Run the parsed command; return its exit code. Heavy modules are imported here, per command."""
    if args.command != "scenarios":
        announce_kernel_compilation()
    if getattr(args, "vehicle", None) is not None:
        _check_plausible(args.vehicle, strict=args.strict)
    if args.command == "scenarios":
        from twisttilt.app.commands import list_scenarios

        for name, description in list_scenarios():
            print(f"{name:<16} {description}")
        return EXIT_OK
    if args.command == "realism":
        from twisttilt.models.hardware import load_hardware
        from twisttilt.studies.realism import SCHEMES as REALISM_SCHEMES
        from twisttilt.studies.realism import columns, format_table

        hw = load_hardware(args.hardware_file) if args.hardware_file is not None else None
        cols = columns(seeds=max(args.seeds, 1), schemes=(args.scheme,) if args.scheme else REALISM_SCHEMES,
                       ablate=args.ablate, integrator=args.integrator, hardware=hw,
                       label="dissertation-2022" if hw is None else args.hardware_file.stem, gains=args.gains,
                       progress=lambda s: print(f"flying {s} …", file=sys.stderr, flush=True))
        print(format_table(cols))
        return EXIT_OK
    if args.command == "calibrate":
        from twisttilt.models.hardware import load_hardware
        from twisttilt.studies.calibrate import check_table, run_calibration, shipped_params, values_table
        from twisttilt.studies.realism import SCHEMES as REALISM_SCHEMES

        c = run_calibration(args.out, trials=max(args.trials, 1), seed=args.seed,
                            schemes=(args.controller,) if args.controller else REALISM_SCHEMES,
                            workers=args.workers, scheduler=args.scheduler, integrator=args.integrator, fit=args.fit,
                            gains=args.gains, progress=lambda line: print(line, file=sys.stderr, flush=True),
                            start=tuple(shipped_params(load_hardware(f)) for f in args.start))
        print(values_table(c.trials))
        print()
        print(check_table(c.best))
        print(f"best trial {c.best['number']} (cost {c.best['cost']:.3g}); wrote {c.path} "
              f"(twisttilt realism --hardware-file {c.path})")
        return EXIT_OK
    if args.command == "margins":
        from twisttilt.app.commands import run_margins

        mo = run_margins(controller=args.controller, gains=args.gains, out=args.out, vehicle=args.vehicle)
        print(mo.table)
        print("GM: gain margin (increase), PM: phase margin at the crossover wc; growth: real part of the dominant "
              "closed-loop pole (> 0 grows), w_d its frequency, zeta_d its damping, zeta_min the least damped pole of "
              "the high-level loop, zeta_in of the faster inner modes (joint loops, sampling)")
        for p in mo.files:
            print(f"wrote {p}")
        return EXIT_OK
    if args.command == "sysid":
        from twisttilt.app.commands import sysid_fit, sysid_fit_summary, sysid_synth

        if args.sysid_command == "synth":
            r = sysid_synth(out=args.out, seed=args.seed, noise_scale=args.noise, vehicle=args.vehicle)
            print(f"wrote {r.truth_path} and {len(r.files)} bench files to {r.out_dir}/")
            return EXIT_OK
        outcome = sysid_fit(bench_dir=args.bench_dir, out=args.out, base=args.base, report=args.report, progress=True)
        print(sysid_fit_summary(outcome))
        _check_fit(outcome.vehicle_path, base=args.base)
        return EXIT_OK
    from twisttilt.app.commands import new_run_dir

    if args.command == "run":
        from twisttilt.app.realtime import run_command

        out = args.out or new_run_dir(Path("runs"), args.scenario, f"run-{args.controller}")
        ro = run_command(scenario=args.scenario, controller=args.controller, fidelity=args.fidelity,
                         vehicle=args.vehicle, seed=args.seed, out=out, gains=args.gains, duration_s=args.duration,
                         link=args.link, priority=args.priority, mavlink=args.mavlink,
                         announce=lambda line: print(line, flush=True), signing_key=args.signing_key,
                         failsafes=args.failsafes, warn=lambda line: print(line, file=sys.stderr, flush=True),
                         mocap=args.mocap, bind=args.bind)
        m, t = ro.metrics, ro.flight.timing
        status = "stopped by a signal" if ro.flight.stopped else "completed" if m["completed"] else (
            f"FAILED: {m['failure']}")
        print(f"{m['scenario']} | {m['controller']} | {'link ' + args.link if args.link else m['fidelity']} | "
              f"{status} | {len(ro.flight.log)} ticks")
        if t is not None:
            print(f"100 Hz: period error p50/p99/max {t.period_error_p50_s * 1e3:.3f}/{t.period_error_p99_s * 1e3:.3f}/"
                  f"{t.period_error_max_s * 1e3:.3f} ms, {t.late_ticks} late ticks (> {t.late_after_s * 1e3:g} ms)")
        if ro.link_stats and ro.link_stats.get("pose_latency_s"):
            lat = ro.link_stats["pose_latency_s"]
            print(f"pose latency p50/p99/max {lat['p50'] * 1e3:.3f}/{lat['p99'] * 1e3:.3f}/{lat['max'] * 1e3:.3f} ms")
        print(f"wrote {ro.out_dir}/")
        return EXIT_OK if m["completed"] or ro.flight.stopped else EXIT_RUN_FAILED
    if args.command == "sim-vehicle":
        from twisttilt.app.realtime import sim_vehicle_command

        st = sim_vehicle_command(scenario=args.scenario, fidelity=args.fidelity, vehicle=args.vehicle, seed=args.seed,
                                 host=args.host, port=args.port, stats_out=args.stats,
                                 announce=lambda line: print(line, flush=True), priority=args.priority,
                                 duration_s=args.duration, pose_outages=args.pose_outage,
                                 warn=lambda line: print(line, file=sys.stderr, flush=True))
        if not st.get("served"):
            print("no runtime said HELLO", file=sys.stderr)
            return EXIT_RUN_FAILED
        print(f"served {st['ticks']} ticks ({st['ended']}); {st['late_commands']} late commands", flush=True)
        return EXIT_OK

    if args.command == "compare":
        from twisttilt.app.commands import charge_section
        from twisttilt.app.experiments import run_compare
        from twisttilt.control.gains import GainFile, load_gains, load_tuned

        if args.tuned is not None and (args.gains_12 or args.gains_6):
            raise InputError("--tuned DIR and --gains-12/--gains-6 FILE both choose gains; give one of them")
        preset = {s: GainFile.preset(args.gains, s) for s in SCHEMES} if args.gains is not None else {}
        gains = preset | (load_tuned(args.tuned) if args.tuned is not None else {
            s: load_gains(p) for s, p in (("12-input", args.gains_12), ("6-input", args.gains_6)) if p})
        out = args.out or new_run_dir(Path("runs"), args.scenario, "compare")
        c = run_compare(scenario=args.scenario, seeds=args.seeds, out=out, fidelity=args.fidelity,
                        vehicle=args.vehicle, progress=True, charge=charge_section, gains=gains,
                        allocators=tuple(a for a in args.allocators.split(",") if a), overwrite=args.overwrite)
        print(f"{c.n_runs} runs, {'all completed' if c.completed else f'{c.failures} FAILED'}")
        print(f"wrote {c.html_path} and {c.md_path}")
        return EXIT_OK if c.completed else EXIT_RUN_FAILED
    if args.command == "experiments":
        from twisttilt.app.commands import charge_section
        from twisttilt.app.experiments import run_experiments

        out = args.out or new_run_dir(Path("runs"), "experiments", args.fidelity)
        e = run_experiments(out=out, fidelity=args.fidelity, seeds=args.seeds, vehicle=args.vehicle,
                            progress=True, charge=charge_section, gains=args.gains, overwrite=args.overwrite)
        print(f"{len(e.reports)} scenario reports; index: {e.index_html}")
        return EXIT_OK if e.completed else EXIT_RUN_FAILED
    if args.command == "sweep":
        from twisttilt.control.gains import resolve_gains
        from twisttilt.studies.sweep import run_sweep

        if args.resume is not None:
            from twisttilt.studies.sweep import resume_sweep

            sw = resume_sweep(args.resume, scheduler=args.scheduler, workers=args.workers, progress=True,
                              command=command)
            print(f"{len(sw.table)} runs, {len(sw.table) - sw.failed} completed, {sw.failed} failed, "
                  f"{sw.wall_s:.1f} s wall for the missing ones")
            print(f"wrote {sw.out_dir}/ ({', '.join(p.name for p in sw.files)})")
            return EXIT_OK
        if args.runs is None:
            raise InputError("sweep: --runs K is required (or --resume DIR to finish an interrupted sweep)")
        out = args.out or new_run_dir(Path("runs"), args.scenario, "sweep")
        gain_file = resolve_gains(args.gains, args.controller) if args.gains is not None else None
        sw = run_sweep(scenario=args.scenario, runs=args.runs, vary=args.vary, out=out, controller=args.controller,
                       fidelity=args.fidelity, vehicle=args.vehicle, root_seed=args.seed, gains=gain_file,
                       duration_s=args.duration, scheduler=args.scheduler, workers=args.workers, progress=True,
                       integrator=args.integrator, command=command)
        print(f"{len(sw.table)} runs, {len(sw.table) - sw.failed} completed, {sw.failed} failed, "
              f"{sw.wall_s:.1f} s wall")
        print(f"wrote {sw.out_dir}/ ({', '.join(p.name for p in sw.files)})")
        return EXIT_OK
    if args.command == "tune" and args.resume is not None:
        from twisttilt.studies.tune import resume_tune

        t = resume_tune(args.resume, controller=args.controller, scheduler=args.scheduler, workers=args.workers,
                        progress=True)
        print(f"{len(t.trials)} trials; objective {t.best_value:.4g} (Table 5.1: {t.baseline_value:.4g})")
        print(f"wrote {t.gains_path} (fly --gains {t.gains_path}; compare --tuned {args.resume})")
        return EXIT_OK
    if args.command == "tune":
        from twisttilt.control.gains import resolve_gains
        from twisttilt.studies.tune import run_tune

        out = args.out or new_run_dir(Path("runs"), args.scenario, f"tune-{args.controller}")
        t = run_tune(controller=args.controller, out=out, trials=args.trials, scenario=args.scenario,
                     duration_s=args.duration, seeds=args.seeds, fidelity=args.fidelity, vehicle=args.vehicle,
                     root_seed=args.seed, batch=args.batch, scheduler=args.scheduler, workers=args.workers,
                     progress=True, command=command,
                     gains=resolve_gains(args.gains, args.controller) if args.gains is not None else None)
        base = "Table 5.1" if args.gains is None else f"base {args.gains}"
        print(f"{args.trials} trials in {t.wall_s:.1f} s; objective {t.best_value:.4g} "
              f"({base}: {t.baseline_value:.4g})")
        print(f"wrote {t.gains_path} (fly --gains {t.gains_path}; compare --tuned {out})")
        return EXIT_OK
    from twisttilt.app.commands import run_fly, summary_table

    outcome = run_fly(
        scenario=args.scenario, controller=args.controller, fidelity=args.fidelity, seed=args.seed,
        out=args.out, vehicle=args.vehicle, effects_off=tuple(e for e in args.off.split(",") if e),
        effects_on=tuple(e for e in args.on.split(",") if e), gains=args.gains, integrator=args.integrator,
        overwrite=args.overwrite, allocator=args.allocator, supply_compensation=not args.no_supply_compensation,
        progress=True, hardware=args.hardware,
    )
    m = outcome.metrics
    sim_s = float(outcome.result.log.columns["time_s"][-1]) if len(outcome.result.log) else 0.0
    status = "completed" if m["completed"] else f"FAILED: {m['failure']}"
    print(f"{m['scenario']} | {m['controller']} | {m['fidelity']} model | {status}")
    print(summary_table(m))
    rtf = sim_s / max(outcome.wall_s, 1e-9)
    print(f"simulated {sim_s:.1f} s in {outcome.wall_s:.2f} s wall ({rtf:.0f}× real time)")
    print(f"wrote {outcome.out_dir}/")
    return EXIT_OK if m["completed"] else EXIT_RUN_FAILED


if __name__ == "__main__":
    sys.exit(main())
