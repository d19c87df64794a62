"""Each plot function writes a PNG of FIGSIZE x DPI pixels from small synthetic inputs."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from biomassfe.scenarios import metrics as M
from biomassfe.scenarios import plots as P
from biomassfe.scenarios.design import throughput

SIZE = (round(P.FIGSIZE[0] * P.DPI), round(P.FIGSIZE[1] * P.DPI))


def png_size(path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG"
    assert len(data) > 5000, "suspiciously small PNG"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def discharge():
    t = np.linspace(0.0, 6.0, 301)
    r = np.where(t < 3.0, 4.0 * np.clip(t / 0.5, 0, 1), 2.5)
    m = np.concatenate(([0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))))
    return t, m


def test_plot_discharge(tmp_path, discharge):
    t, m = discharge
    w = M.steady_window(t, m)
    stages = M.flow_stages(t, m)
    out = P.plot_discharge(t, m, tmp_path / "sub" / "m.png", window=w, stages=stages,
                           reference_rate=3.0, label="W = 60 mm", title="test")
    assert out.exists() and png_size(out) == SIZE


def test_plot_outlet_profiles(tmp_path):
    x = (np.arange(6) + 0.5) * 0.005
    t = np.linspace(0, 1, 11)
    vy = -np.tile(1 - (x / 0.03) ** 2, (11, 1))
    p = M.outlet_profiles(t, x, np.full((11, 6), 250.0), vy, window=(0.2, 0.8))
    out = P.plot_outlet_profiles(p, tmp_path / "p.png", title="W = 60 mm")
    assert png_size(out) == SIZE


def test_plot_mfi_map(tmp_path):
    t = np.linspace(0, 4, 41)
    z = (np.arange(10) + 0.5) / 10
    T, Z = np.meshgrid(t, z, indexing="ij")
    vc = np.where(T > 0.5 + Z, 1.0 / (0.1 + Z), 0.0)
    vw = np.where(T > 0.8 + Z, 0.6 * vc, 0.0)
    vw = np.where(Z > 1.3 - 0.2 * T, np.nan, vw)
    vc = np.where(Z > 1.2 - 0.2 * T, np.nan, vc)
    mm = M.mass_flow_index_map(t, z, vw, vc)
    out = P.plot_mfi_map(mm, tmp_path / "mfi.png", title="mass flow")
    assert png_size(out) == SIZE


def test_plot_rate_vs_width(tmp_path):
    def ref(W):
        return throughput(W, L=0.4, mu_deg=30, phi_c_deg=47.3, rho_p=430, d50=1e-3)

    W = np.array([0.02, 0.04, 0.06, 0.08])
    pts = [dict(W=w, q=1.05 * ref(w), q_std=0.1) for w in W[1:]]
    pts.append(dict(W=0.02, q=0.001, q_std=0.0, arching=True))
    out = P.plot_rate_vs_width(pts, tmp_path / "qw.png", reference=ref, title="mu = 30 deg")
    assert png_size(out) == SIZE


@pytest.mark.parametrize("gridded", [True, False])
def test_plot_chart(tmp_path, gridded):
    phi_w = np.linspace(5, 45, 5)
    mu = np.linspace(10, 40, 4)
    PW, MU = np.meshgrid(phi_w, mu)
    mfi = np.clip(1.0 - PW / 60 - MU / 60, 0, 1)
    if gridded:
        args = (phi_w, mu, mfi)
    else:
        args = (PW.ravel(), MU.ravel(), mfi.ravel())
    out = P.plot_chart(*args, tmp_path / f"chart{gridded}.png",
                       xlabel="wall friction angle $\\phi_w$ [deg]",
                       ylabel="hopper half angle $\\mu$ [deg]", level=0.3, cbar_label="MFI [-]")
    assert png_size(out) == SIZE


def test_plot_chart_of_points_on_one_line(tmp_path):
    """Searches at one wall friction only (three half angles): no contour to draw, the points
    coloured by value; a chart of two points is refused."""
    mu = np.array([24.4, 30.0, 36.0])
    out = P.plot_chart(np.full(3, 8.5), mu, np.array([20.4, 20.8, 33.4]),
                       tmp_path / "line.png", xlabel="phi_w [deg]", ylabel="mu [deg]",
                       cbar_label="W_cr [mm]")
    assert png_size(out) == SIZE
    with pytest.raises(ValueError, match="at least 3 finite points"):
        P.plot_chart(np.full(2, 8.5), mu[:2], np.array([20.4, 20.8]), tmp_path / "two.png",
                     xlabel="x", ylabel="y", cbar_label="v")


def test_plot_series(tmp_path):
    x = np.array([0.095, 0.3, 0.5, 0.8])
    out = P.plot_series(x, {"q_m": [3.0, 2.6, 2.8, 3.2], "q_m^s": [2.7, 2.0, 1.9, 1.8]},
                        tmp_path / "s.png", xlabel="moisture content [-]",
                        ylabel="mass flow rate [kg/s]", reference=lambda v: 3.0 + 0 * v)
    assert png_size(out) == SIZE
