"""The recovery of EGM96's coefficients from gravitas' accelerations alone (`gravity.models` describes the method).

The radial component on the sphere r = GRAVITAS_RADIUS_M at the N + 1 Gauss-Legendre latitudes and 2N + 2
longitudes is band-limited to degree N, so an FFT in longitude and Gauss-Legendre quadrature in latitude return C, S
to round-off; GM from the degree-0 output.
"""

from __future__ import annotations

import os
import sys

import numpy as np

from rapins_grav.gravity.legendre import legendre_rows
from rapins_grav.gravity.progress import EtaProgress


GRAVITAS_RADIUS_M = 6378137.0       # the sphere of the analysis: C20 = the published EGM96 value with this radius
INPROCESS_MAX_DEGREE = 150          # recoveries up to this degree run in the calling process
def gauss_legendre_grid(nmax: int):
    """The nodes of an exact spherical-harmonic analysis to degree `nmax`.

    Parameters
    ----------
    nmax : int
        The degree.

    Returns
    -------
    psi_rad : numpy.ndarray
        (nmax + 1,) geocentric latitudes, rad, ascending.
    weights : numpy.ndarray
        (nmax + 1,) Gauss-Legendre weights.
    lon_rad : numpy.ndarray
        (2 nmax + 2,) equispaced longitudes, rad.
    """
    x, w = np.polynomial.legendre.leggauss(nmax + 1)
    nlon = 2 * nmax + 2
    return np.arcsin(x), w, 2.0 * np.pi * np.arange(nlon) / nlon


def gravitas_gm() -> float:
    """GM of gravitas' EGM96: the degree-0 acceleration times r^2.

    Returns
    -------
    float
        GM, m^3/s^2.
    """
    import gravitas

    r = np.array([[GRAVITAS_RADIUS_M / 1e3, 0.0, 0.0]])
    return float(-gravitas.earth_acceleration(r, 0)[0, 0] * (GRAVITAS_RADIUS_M / 1e3) ** 2 * 1e9)


def _gravitas_radial_rows(args) -> np.ndarray:
    """Radial gravitational acceleration (m/s^2) on the sphere r = GRAVITAS_RADIUS_M at latitudes `psi` (rows) and
    longitudes `lon`, from gravitas (one (n, 3) call per row: a 1-D input silently returns garbage)."""
    import gravitas

    psi, lon, nmax = args
    out = np.empty((psi.size, lon.size))
    for i, p in enumerate(psi):
        er = np.column_stack([np.cos(p) * np.cos(lon), np.cos(p) * np.sin(lon), np.full(lon.size, np.sin(p))])
        acc = gravitas.earth_acceleration(np.ascontiguousarray(er * (GRAVITAS_RADIUS_M / 1e3)), int(nmax)) * 1e3
        out[i] = np.einsum("ij,ij->i", acc, er)
    return out


def default_workers() -> int:
    """The default number of processes of a coefficient recovery: min(2, cpu count).

    Returns
    -------
    int
    """
    return max(1, min(2, os.cpu_count() or 1))


def RecoveryProgress(label: str, total_rows: int, *, stream=None, tty: bool | None = None) -> EtaProgress:
    """The progress of a coefficient recovery: latitude rows done of `total_rows`.

    Every row costs the same: 2N + 2 gravitas calls of ~N^2 work.

    Parameters
    ----------
    label : str
        The model's name, shown first.
    total_rows : int
        The number of latitude rows.
    stream : file-like, optional
        Where to write (default stderr).
    tty : bool, optional
        Redraw in place (default: whether the stream is a terminal).

    Returns
    -------
    EtaProgress
    """
    return EtaProgress(label, "coefficient recovery", total_rows, unit="latitude rows", stream=stream, tty=tty)


def recover_gravitas(label: str, n: int, workers, progress) -> tuple[np.ndarray, np.ndarray, float]:
    """EGM96's coefficients to degree `n` recovered from gravitas' radial acceleration on a Gauss-Legendre grid.

    Parameters
    ----------
    label : str
        The model's name, in the progress messages.
    n : int
        The degree.
    workers : int or None
        Processes (None: `default_workers()`; degrees up to INPROCESS_MAX_DEGREE run in this process).
    progress : bool or callable
        False, True (a RecoveryProgress on stderr) or a callable (rows done, rows in all).

    Returns
    -------
    C, S : numpy.ndarray
        (n + 1, n + 1) fully normalized coefficients on the sphere of radius GRAVITAS_RADIUS_M.
    gm : float
        GM, m^3/s^2 (`gravitas_gm`).
    """
    psi, w, lon = gauss_legendre_grid(n)
    workers = default_workers() if workers is None else max(1, int(workers))
    if n <= INPROCESS_MAX_DEGREE:
        workers = 1                # ~3 s at 120: not worth starting processes
    report = None
    if callable(progress):
        report = progress
    elif progress:
        print(f"[{label}] recovering the coefficients to degree {n} from gravitas ({psi.size * lon.size} "
              f"evaluations, {workers} process{'es' if workers > 1 else ''}; cached afterwards)", file=sys.stderr,
              flush=True)
        bar = RecoveryProgress(label, psi.size)
        report = lambda done, total: bar.update(done)   # noqa: E731
    g_r = _radial_grid(psi, lon, n, workers, report)
    gm = gravitas_gm()
    C, S = analyse_radial(g_r, psi, w, n, gm, GRAVITAS_RADIUS_M)
    return C, S, gm


def _radial_grid(psi, lon, n: int, workers: int, report) -> np.ndarray:
    """gravitas' radial acceleration (m/s^2) at the latitudes psi (rows) and longitudes lon (rad), in this process
    or over `workers` processes, calling report(rows done, rows in all) as the rows finish."""
    g_r = np.empty((psi.size, lon.size))
    done = 0
    if workers == 1:
        step = max(1, psi.size // 100)
        for a in range(0, psi.size, step):
            g_r[a:a + step] = _gravitas_radial_rows((psi[a:a + step], lon, n))
            done += psi[a:a + step].size
            if report is not None:
                report(done, psi.size)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # interleaved rows: near-equal work per chunk, 20 chunks per worker for the progress (a chunk of ~9 rows
        # at degree 360). "fork" where there is one: "spawn" would re-run an unguarded __main__ script in every
        # worker
        n_chunks = min(psi.size, 20 * workers)
        chunks = [np.arange(k, psi.size, n_chunks) for k in range(n_chunks)]
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx) as pool:
            futures = {pool.submit(_gravitas_radial_rows, (psi[idx], lon, n)): idx for idx in chunks}
            for fut in as_completed(futures):
                idx = futures[fut]
                g_r[idx] = fut.result()
                done += idx.size
                if report is not None:
                    report(done, psi.size)
    return g_r


def analyse_radial(g_r: np.ndarray, psi: np.ndarray, w: np.ndarray, nmax: int, gm: float, a: float):
    """Coefficients from the radial gravitational acceleration on a Gauss-Legendre grid.

    Exact for a field band-limited to nmax: g_r = -GM/a^2 sum (n + 1) sum_m (C cos + S sin) P_nm.

    Parameters
    ----------
    g_r : numpy.ndarray
        (nmax + 1, 2 nmax + 2) radial acceleration, m/s^2, on the sphere r = a at the latitudes psi (rows) and
        equispaced longitudes (columns).
    psi : numpy.ndarray
        (nmax + 1,) Gauss-Legendre latitudes, rad.
    w : numpy.ndarray
        (nmax + 1,) their weights.
    nmax : int
        The degree.
    gm : float
        GM, m^3/s^2.
    a : float
        The sphere's radius, m.

    Returns
    -------
    C, S : numpy.ndarray
        (nmax + 1, nmax + 1) fully normalized coefficients.
    """
    nlon = g_r.shape[1]
    f = np.fft.rfft(g_r, axis=1) / nlon
    am = 2.0 * f.real[:, :nmax + 1]
    bm = -2.0 * f.imag[:, :nmax + 1]
    am[:, 0] /= 2.0
    wa, wb = w[:, None] * am, w[:, None] * bm
    norm = np.where(np.arange(nmax + 1) == 0, 2.0, 4.0)    # int P_nm^2 dx over -1..1 for 4 pi normalization
    C = np.zeros((nmax + 1, nmax + 1))
    S = np.zeros((nmax + 1, nmax + 1))
    for n, p, _ in legendre_rows(psi, nmax):
        k = n + 1
        scale = -gm / a ** 2 * (n + 1)
        C[n, :k] = (wa[:, :k] * p[:, :k]).sum(0) / norm[:k] / scale
        S[n, :k] = (wb[:, :k] * p[:, :k]).sum(0) / norm[:k] / scale
    return C, S
