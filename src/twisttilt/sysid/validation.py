"""Validation on the single-arm bench (dissertation section 4.3.3, Figs. 4.8 and 4.9).

The bench runs: one arm with its housing fixed to the table, the α and β loops (Table 5.2 gains) tracking step
references set by hand, the propeller off (Fig. 4.8) or at 75 % of its maximum speed (Fig. 4.9, where the
precession couples the joints). :func:`synth_single_arm` writes them from a true vehicle on the multibody bench
(:func:`twisttilt.sim.bench.fly_bench`); :func:`write_validation_report` simulates the same runs — the same
references and propeller speed, read back from the files — with a fitted vehicle and reports, per joint and run,
the RMS and largest difference between simulation and bench, with the overlaid traces.

File format (:data:`SINGLE_ARM`): ``single_arm_<label>.csv`` with ``time [s]``, for each joint ``<joint>_ref [rad]``
(the reference) and ``<joint> [rad]`` (the encoder reading), and the constant line
``# propeller_speed_fraction [1] = <fraction of the rotor's maximum speed>``.
"""

from __future__ import annotations

import base64
import functools
import io
import json
import math
from pathlib import Path

import numpy as np

from twisttilt.clock import LOW_LEVEL_HZ
from twisttilt.files import write_atomic
from twisttilt.models import actuators as act
from twisttilt.scenarios import BenchSpec, JointSetpoint, Scenario, load_scenario
from twisttilt.sysid.csvio import BenchTable, write_bench_csv
from twisttilt.sysid.formats import BenchFormat
from twisttilt.sysid.result import BenchDataError
from twisttilt.vehicle.params import Vehicle

CONTROL_DT_S = 1.0 / LOW_LEVEL_HZ
"""Sample period of the bench runs: the 500 Hz joint loops (:func:`fly_bench` logs at that rate)."""
JOINTS = ("alpha", "beta")
"""The joints of the single-arm bench files (the arm's chain, as in the vehicle file)."""
RUNS = {"off": "single-arm-off", "75": "single-arm-75"}
"""The bench runs :func:`synth_single_arm` writes: file label → built-in scenario (Figs. 4.8 and 4.9)."""
NOISE_ENCODER_COUNTS = 0.5
"""Encoder noise (1σ, counts) added before quantization at ``noise_scale = 1``."""

SINGLE_ARM = BenchFormat(
    key="single-arm",
    pattern="single_arm_*.csv",
    description="single-arm bench runs (section 4.3.3, Figs. 4.8/4.9): α and β references and encoder "
    "readings under the Table 5.2 loops, propeller at a fixed fraction of its maximum speed",
    columns={"time": "s", **{f"{j}_ref": "rad" for j in JOINTS}, **{j: "rad" for j in JOINTS}},
    constants={"propeller_speed_fraction": "1"},
    min_rows=50,
    time_column="time",
)


@functools.lru_cache(maxsize=8)
def _bench_run(vehicle: Vehicle, scenario: Scenario) -> dict[str, np.ndarray]:
    """Return the columns of :func:`fly_bench` (deterministic on the single arm, so cached per vehicle)."""
    from twisttilt.sim.bench import fly_bench

    result = fly_bench(vehicle, scenario)
    if not result.completed:
        raise RuntimeError(f"single-arm run {scenario.name} failed on vehicle {vehicle.name}: {result.failure}")
    frame = result.log.to_frame()
    return {
        c: frame[c].to_numpy() for c in ("time_s", *(f"{j}_ref_rad_1" for j in JOINTS), *(f"{j}_rad_1" for j in JOINTS))
    }


def synth_single_arm(
    true_vehicle: Vehicle, out_dir: Path, *, rng: np.random.Generator, noise_scale: float
) -> list[Path]:
    """Write ``single_arm_off.csv`` and ``single_arm_75.csv`` (Figs. 4.8, 4.9) from ``true_vehicle``; return them.

    Each is the built-in scenario of :data:`RUNS` (replayed as :func:`bench_scenario` will read it back) flown on
    the multibody single-arm bench; the joint columns are
    the encoder readings of the true angles plus ``noise_scale`` × :data:`NOISE_ENCODER_COUNTS` counts of
    Gaussian noise before quantization, sampled at the 500 Hz loop rate.
    """
    if not (math.isfinite(noise_scale) and noise_scale >= 0):
        raise ValueError(f"noise_scale must be finite and ≥ 0, got {noise_scale}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    motors = {j.name: j.motor for j in true_vehicle.arms[0].joints}
    paths = []
    for label, name in RUNS.items():
        builtin = load_scenario(name)
        t = np.arange(round(builtin.duration_s / CONTROL_DT_S) + 1) * CONTROL_DT_S
        path = out_dir / f"single_arm_{label}.csv"
        scenario = _replay(
            path.name, t, builtin.bench.joint_reference(JOINTS, t), builtin.bench.propeller_speed_fraction
        )
        run = _bench_run(true_vehicle, scenario)
        cols: dict[str, tuple[str, np.ndarray]] = {"time": ("s", run["time_s"])}
        for j in JOINTS:
            cols[f"{j}_ref"] = ("rad", run[f"{j}_ref_rad_1"])
        for j in JOINTS:
            counts = motors[j].encoder_counts_per_rev
            true = run[f"{j}_rad_1"]
            noisy = true + rng.normal(0.0, noise_scale * NOISE_ENCODER_COUNTS * 2 * math.pi / counts, true.shape)
            cols[j] = ("rad", act.encoder_angle(noisy, counts_per_rev=counts))
        frac = scenario.bench.propeller_speed_fraction
        write_bench_csv(
            path,
            cols,
            constants={"propeller_speed_fraction": ("1", frac)},
            comment=f"single-arm bench run {name} (section 4.3.3)\nsynthetic: multibody bench of "
            f"vehicle {true_vehicle.name}, noise_scale {noise_scale:g}",
        )
        paths.append(path)
    return paths


def bench_scenario(table: BenchTable) -> Scenario:
    """Return the single-arm :class:`Scenario` that replays a bench file: its references as setpoints.

    A setpoint is placed wherever a reference column changes (and at the first sample); the propeller speed
    is the file's ``propeller_speed_fraction``. Raises BenchDataError if that fraction is outside [0, 1].
    """
    frac = table.constant("propeller_speed_fraction", "1")
    if not 0.0 <= frac <= 1.0:
        raise BenchDataError(
            table.path,
            f"propeller_speed_fraction {frac:g}: expected a number in [0, 1]",
            line=table.constant_lines["propeller_speed_fraction"],
        )
    refs = np.stack([table.columns[f"{j}_ref"] for j in JOINTS], axis=1)
    return _replay(table.path.name, table.columns["time"], refs, frac)


def _replay(file_name: str, t: np.ndarray, refs: np.ndarray, frac: float) -> Scenario:
    """Return the replay scenario of references ``refs`` ``(K, n_joints)`` rad at times ``t`` ``(K,)`` s.

    Values are taken at the 10 significant digits of a bench file, so that the scenario built before a file
    is written equals the one read back from it (and the cached simulation of the true vehicle is reused).
    """

    def r(x: float) -> float:
        return float(f"{float(x):.10g}")

    t = np.array([r(x) for x in t])
    refs = np.vectorize(r)(refs)
    change = np.ones(len(t), dtype=bool)
    change[1:] = np.any(refs[1:] != refs[:-1], axis=1)
    setpoints = tuple(
        JointSetpoint(float(t[k] - t[0]), tuple((j, float(refs[k, i])) for i, j in enumerate(JOINTS)))
        for k in np.flatnonzero(change)
    )
    return Scenario(
        name=Path(file_name).stem,
        description=f"replay of {file_name}",
        duration_s=float(t[-1] - t[0]),
        initial=(0.0,) * 6,
        slew_rate=(math.inf,) * 6,
        setpoints=(),
        source=file_name,
        kind="single-arm",
        bench=BenchSpec(r(frac), setpoints),
    )


def validation_errors(vehicle: Vehicle, bench_dir: Path) -> dict[str, dict]:
    """Return, per bench file label, the simulated and bench traces and the error per joint (rad).

    ``{label: {"time_s", "<joint>_ref_rad", "<joint>_bench_rad", "<joint>_sim_rad" arrays,
    "errors": {joint: {"rms_error_rad", "max_error_rad"}}}}``; the simulation (at the 500 Hz loop rate) is
    interpolated onto the file's times. Raises BenchDataError for bad or missing files.
    """
    files = SINGLE_ARM.files(bench_dir)
    if not files:
        raise BenchDataError(Path(bench_dir) / SINGLE_ARM.pattern, "no single-arm bench file")
    out: dict[str, dict] = {}
    for path in files:
        table = SINGLE_ARM.read(path)
        scenario = bench_scenario(table)
        sim = _bench_run(vehicle, scenario)
        t = table.columns["time"]
        rec: dict = {"time_s": t, "propeller_speed_fraction": scenario.bench.propeller_speed_fraction, "errors": {}}
        for j in JOINTS:
            s = np.interp(t - t[0], sim["time_s"], sim[f"{j}_rad_1"])
            e = s - table.columns[j]
            rec[f"{j}_ref_rad"] = table.columns[f"{j}_ref"]
            rec[f"{j}_bench_rad"] = table.columns[j]
            rec[f"{j}_sim_rad"] = s
            rec["errors"][j] = {
                "rms_error_rad": float(np.sqrt(np.mean(e * e))),
                "max_error_rad": float(np.max(np.abs(e))),
            }
        out[path.stem.removeprefix("single_arm_")] = rec
    # Propeller off first (Fig. 4.8), then faster (Fig. 4.9).
    return dict(sorted(out.items(), key=lambda kv: kv[1]["propeller_speed_fraction"]))


def validation_figure(runs: dict[str, dict], title: str):
    """Return a figure: per run a column with α and β and the error sim − bench (deg). The bench data are drawn thick
    and light, the simulation thin, dashed and on top, the reference dotted black: all three stay visible where
    they agree."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(runs)
    fig, axes = plt.subplots(
        len(JOINTS) + 1, len(labels), figsize=(6.5 * len(labels), 2.4 * (len(JOINTS) + 1)), sharex="col", squeeze=False
    )
    for c, label in enumerate(labels):
        r = runs[label]
        t = r["time_s"]
        for i, j in enumerate(JOINTS):
            ax = axes[i, c]
            ax.plot(t, np.degrees(r[f"{j}_ref_rad"]), color="k", ls=":", lw=1.0, zorder=4, label="reference")
            ax.plot(t, np.degrees(r[f"{j}_bench_rad"]), lw=3.2, color="tab:orange", alpha=0.7, zorder=2,
                    label="bench")
            ax.plot(t, np.degrees(r[f"{j}_sim_rad"]), lw=1.1, ls="--", color="tab:blue", zorder=3,
                    label="simulation (fitted)")
            ax.set_ylabel(f"{j} (deg)")
            ax.grid(alpha=0.3)
        ax = axes[-1, c]
        for k, j in enumerate(JOINTS):  # the first joint thick below, the next ones thin and translucent on top
            ax.plot(t, np.degrees(r[f"{j}_sim_rad"] - r[f"{j}_bench_rad"]), lw=1.6 if k == 0 else 0.7,
                    alpha=1.0 if k == 0 else 0.75, zorder=2 + k, label=f"{j}")
        ax.set_ylabel("sim − bench (deg)")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        axes[0, c].set_title(f"single_arm_{label}: propeller at {100 * r['propeller_speed_fraction']:.0f} %")
        axes[0, c].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def write_validation_report(fitted_vehicle: Vehicle, bench_dir: Path, out_dir: Path) -> Path:
    """Write ``validation.html`` (self-contained), ``validation.png`` and ``validation.json`` into ``out_dir``.

    The single-arm runs of ``bench_dir`` (:data:`SINGLE_ARM` files) are simulated with ``fitted_vehicle``
    (:func:`validation_errors`) and overlaid on the bench data; the table and the JSON give the RMS and largest
    error per run and joint in rad and degrees, next to the encoder resolution. Returns the HTML path.
    """
    import matplotlib.pyplot as plt

    from twisttilt.analysis.report import relative_path, render

    runs = validation_errors(fitted_vehicle, bench_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    motors = {j.name: j.motor for j in fitted_vehicle.arms[0].joints}
    resolution = {j: 2 * math.pi / motors[j].encoder_counts_per_rev for j in JOINTS}
    doc = {
        "vehicle": fitted_vehicle.name,
        "bench_dir": relative_path(bench_dir, out_dir),
        "encoder_resolution_rad": resolution,
        "runs": {
            label: {
                "file": f"single_arm_{label}.csv",
                "propeller_speed_fraction": r["propeller_speed_fraction"],
                "errors": {
                    j: {
                        **e,
                        "rms_error_deg": math.degrees(e["rms_error_rad"]),
                        "max_error_deg": math.degrees(e["max_error_rad"]),
                    }
                    for j, e in r["errors"].items()
                },
            }
            for label, r in runs.items()
        },
    }
    write_atomic(out_dir / "validation.json", json.dumps(doc, indent=2) + "\n")

    title = f"Single-arm validation of {fitted_vehicle.name}"
    fig = validation_figure(runs, title)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    png = buf.getvalue()
    write_atomic(out_dir / "validation.png", png)

    rows = [
        {"file": r["file"], "propeller": f"{100 * r['propeller_speed_fraction']:.0f} %", "joint": j,
         "rms_deg": f"{e['rms_error_deg']:.3f}", "max_deg": f"{e['max_error_deg']:.3f}",
         "rms_counts": f"{e['rms_error_rad'] / resolution[j]:.2f}"}
        for r in doc["runs"].values() for j, e in r["errors"].items()
    ]
    uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    page = render("validation.html.j2", title=title, bench_dir=relative_path(bench_dir, out_dir), rows=rows,
                  uri=uri)
    path = out_dir / "validation.html"
    write_atomic(path, page)
    return path


__all__ = [
    "JOINTS",
    "RUNS",
    "SINGLE_ARM",
    "bench_scenario",
    "synth_single_arm",
    "validation_errors",
    "validation_figure",
    "write_validation_report",
]
