"""Device propagation of the shared array-API math (what CUDA needs), checked on the CPU.

array-api-strict has fake devices and refuses to combine arrays of two devices, so any constant created without
``device=`` (an ``eye``, an ``arange``, the sign table) fails here exactly as a CPU tensor would beside CUDA
tensors in the torch path.
"""
import numpy as np
import pytest
from conftest import wavy_surface

xs = pytest.importorskip("array_api_strict")

from qreg3d.core.hypotheses import PROPER_SIGNS, consistent_spectra, distinct_spectrum, hypotheses_from_frames  # noqa: E402
from qreg3d.core.refine import kabsch  # noqa: E402
from qreg3d.core.surface import (curvature_frames, fit_local_quadrics, local_frames, neighbourhoods,  # noqa: E402
                            orient_axes_by_moments, pca_frames)


def test_core_math_stays_on_the_input_device():
    pts = wavy_surface(np.random.default_rng(0), 600)
    idx, _ = neighbourhoods(pts, pts[:40], 30)
    dev = xs.Device("device1")
    patches, centres = xs.asarray(pts[idx], device=dev), xs.asarray(pts[:40], device=dev)
    frames = local_frames(fit_local_quadrics(patches, centres))
    R, t, _ = hypotheses_from_frames(centres, centres, frames.axes, frames.axes, signs=PROPER_SIGNS)
    Rk, tk = kabsch(patches[0, ...], patches[0, ...] + 1.0)
    outs = [frames.axes, frames.eigenvalues, frames.gap, R, t, Rk, tk, distinct_spectrum(frames.gap),
            consistent_spectra(frames.eigenvalues, frames.eigenvalues, 1.0),
            orient_axes_by_moments(frames.axes, patches, centres), pca_frames(patches, centres).axes,
            curvature_frames(patches, centres).axes]
    assert all(o.device == dev for o in outs)
    # and the same numbers as numpy
    ref = local_frames(fit_local_quadrics(pts[idx], pts[:40]))
    assert np.allclose(np.asarray(xs.asarray(frames.eigenvalues, device=xs.Device("CPU_DEVICE"))), ref.eigenvalues)
