"""Element lab: the thesis's single-element tests with the Gudehus-Bauer model.

The element lab drives *one material point* of the same constitutive model the finite-element
solver uses through a homogeneous laboratory test, with mixed stress/strain control
(``biomassfe.lab``). This demo runs three of the thesis's chapter-2 element tests:

1. **Oedometer validation (thesis sec. 2.2.2, Fig. 2.1).** Karlsruhe sand with the parameters
   of Table 2.2, loaded oedometrically (radial strain zero) from an isotropic 10 Pa to an axial
   stress of 300 kPa and unloaded, for a dense (e0 = 0.55) and a loose (e0 = 0.77) sample. The
   dense sample compresses less; the lateral stress ratio K0 = sigma_r / sigma_a on loading is
   close to Jaky's 1 - sin(phi_c) = 0.5.
2. **Ring-shear surrogate (sec. 2.3.3, Fig. 2.5(a)).** As-ground pine (Table 2.3) in
   plane-strain simple shear: pre-shear at a normal stress of 10 kPa, unload the shear stress,
   reduce the normal stress to 5 kPa and shear again. The second shearing shows a peak (the
   sample is dense for 5 kPa after pre-shearing at 10 kPa) and then tends to the critical
   state, where the void ratio approaches e_c(p).
3. **Isotropic compression of pine from its loosest state** to 100 kPa: hypoplasticity keeps
   the loosest state on e_i(p) = e_i0 exp(-(3p/h_s)^n) (Table 2.1).

Each test writes a recording (CSV in the biomassfe recording format, compression positive, SI)
and a PNG of the panels a user looks at. ``main(out_dir)`` returns a summary dictionary;
``python demos/element_lab.py [--out DIR]`` prints it (default folder ``outputs/element_lab``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

import constitutive
from biomassfe.lab import programs
from biomassfe.lab.driver import run_element
from biomassfe.lab.output import recording_from_history, run_program
from biomassfe.lab.plot import plot_recording
from biomassfe.recordings import write_recording


def oedometer_fig_2_1(out: Path) -> dict:
    """Karlsruhe sand, oedometer to 300 kPa and back, e0 = 0.55 and 0.77 (Fig. 2.1)."""
    model = constitutive.get("hypoplastic", "karlsruhe-sand")
    recs, result = [], {}
    for e0 in (0.55, 0.77):
        prog = programs.oedometer((300e3, 1e3), e0=e0)
        rec = run_program(model, prog)
        write_recording(out / f"oedometer_karlsruhe_e0_{e0:.2f}.csv", rec)
        c = rec.columns
        peak = int(np.argmax(c["axial_stress_Pa"]))
        loading = slice(1, peak + 1)
        k0 = c["radial_stress_Pa"][loading] / c["axial_stress_Pa"][loading]
        result[f"e0={e0:.2f}"] = {
            "axial_strain_at_300kPa": float(c["axial_strain"][peak]),
            "residual_axial_strain": float(c["axial_strain"][-1]),
            "K0_at_300kPa": float(k0[-1]),
            "void_ratio_final": float(c["void_ratio"][-1]),
        }
        recs.append(rec)
    result["png"] = str(plot_recording(recs, out / "oedometer_karlsruhe.png",
                                       labels=["e0 = 0.55", "e0 = 0.77"],
                                       title="Karlsruhe sand oedometer (thesis Fig. 2.1)"))
    return result


def pine_ring_shear_surrogate(out: Path) -> dict:
    """As-ground pine: pre-shear at 10 kPa, re-shear at 5 kPa (Fig. 2.5(a))."""
    model = constitutive.get("hypoplastic", "pine-as-ground")
    prog = programs.simple_shear(5e3, 1.5, e0=1.2, pre_shear_normal_stress_Pa=10e3,
                                 pre_shear_strain=1.5)
    # run_element() keeps the full stress tensors: e_c needs the mean stress, and the lateral
    # stresses are not columns of a simple-shear recording
    hist = run_element(model, prog)
    rec = recording_from_history(model, prog, hist)
    write_recording(out / "simple_shear_pine.csv", rec)
    c = rec.columns
    ratio = c["shear_stress_Pa"] / c["normal_stress_Pa"]
    names = [st.name for st in prog.stages]
    pre = hist.stage == names.index("pre-shear")
    second = hist.stage == names.index("shear")
    p_end = -np.trace(hist.stress[-1]) / 3.0
    e_c = float(model.params.limit_void_ratios(p_end)[1])
    png = plot_recording(rec, out / "simple_shear_pine.png", labels=["pine, as-ground"],
                         title="Pine simple shear: pre-shear 10 kPa, shear 5 kPa "
                         "(thesis Fig. 2.5(a))")
    return {
        "tau_over_sigma_pre_shear_end": float(ratio[pre][-1]),
        "tau_over_sigma_peak": float(ratio[second].max()),
        "tau_over_sigma_end": float(ratio[-1]),
        "void_ratio_end": float(c["void_ratio"][-1]),
        "e_c_at_end": e_c,
        "png": str(png),
    }


def pine_isotropic_loosest(out: Path) -> dict:
    """As-ground pine from e_i(10 Pa) to 100 kPa: stays on e_i(p)."""
    model = constitutive.get("hypoplastic", "pine-as-ground")
    e_start = float(model.params.limit_void_ratios(10.0)[2])
    rec = run_program(model, programs.isotropic(e0=e_start, to_pressure_Pa=100e3))
    write_recording(out / "isotropic_pine.csv", rec)
    c = rec.columns
    e_i = model.params.limit_void_ratios(c["mean_stress_Pa"])[2]
    png = plot_recording(rec, out / "isotropic_pine.png", labels=["pine, from e_i(10 Pa)"],
                         title="Pine isotropic compression from the loosest state")
    return {
        "e0": e_start,
        "void_ratio_at_100kPa": float(c["void_ratio"][-1]),
        "max_relative_deviation_from_e_i": float(np.abs(c["void_ratio"] / e_i - 1).max()),
        "png": str(png),
    }


def main(out_dir: str | Path = "outputs/element_lab") -> dict:
    """Run the three tests, write CSVs and PNGs into ``out_dir``; returns a summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    summary = {
        "oedometer_karlsruhe": oedometer_fig_2_1(out),
        "simple_shear_pine": pine_ring_shear_surrogate(out),
        "isotropic_pine": pine_isotropic_loosest(out),
    }
    summary["seconds"] = time.perf_counter() - t0
    summary["files"] = sorted(str(p) for p in out.iterdir())
    return summary


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="outputs/element_lab", help="output folder")
    args = parser.parse_args()
    s = main(args.out)
    oed = s["oedometer_karlsruhe"]
    print("Karlsruhe sand oedometer to 300 kPa and back (thesis Fig. 2.1, Table 2.2):")
    for key in ("e0=0.55", "e0=0.77"):
        r = oed[key]
        print(f"  {key}: axial strain at 300 kPa {r['axial_strain_at_300kPa']:.4f}, residual "
              f"{r['residual_axial_strain']:.4f}, K0 at 300 kPa {r['K0_at_300kPa']:.3f}")
    ss = s["simple_shear_pine"]
    print("Pine simple shear, pre-shear at 10 kPa then 5 kPa (Fig. 2.5(a)):")
    print(f"  tau/sigma_n: end of pre-shear {ss['tau_over_sigma_pre_shear_end']:.3f}, peak "
          f"{ss['tau_over_sigma_peak']:.3f}, end {ss['tau_over_sigma_end']:.3f}")
    print(f"  void ratio at the end {ss['void_ratio_end']:.4f}, e_c(p) {ss['e_c_at_end']:.4f}")
    iso = s["isotropic_pine"]
    print(f"Pine isotropic compression from e_i(10 Pa) = {iso['e0']:.4f}: e(100 kPa) = "
          f"{iso['void_ratio_at_100kPa']:.4f}, largest deviation from e_i(p) "
          f"{100 * iso['max_relative_deviation_from_e_i']:.4f} %")
    print(f"{len(s['files'])} files in {args.out} ({s['seconds']:.1f} s):")
    for f in s["files"]:
        print(f"  {f}")
