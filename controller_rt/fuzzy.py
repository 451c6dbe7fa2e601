"""The fuzzy switching term of eqs 26-28: three sets on sigma, three output singletons.

Inputs N, ZE, P partition [-phi, phi] with triangles (N and P saturate beyond it); the rule
base of Table 1 maps N->P, ZE->ZE, P->N; outputs are singletons {+W, 0, -W}; eq 28 is the
centroid of the fired singletons. With these symmetric triangles it equals -W*sat(sigma/phi),
which a test checks; the inference is still done as written so other sets can be tried.
"""
from __future__ import annotations

from suspension_hil import kernel


class FuzzySwitching:
    """The sets and singletons of one law; the inference is the compiled
    kernel.fuzzy_switching that the law's step calls."""

    def __init__(self, phi: float, w: float):
        self.phi, self.w = phi, w

    def memberships(self, sigma: float) -> tuple[float, float, float]:
        """Degrees of N, ZE, P for `sigma`."""
        return kernel.fuzzy_memberships(sigma, self.phi)

    def __call__(self, sigma: float) -> float:
        return float(kernel.fuzzy_switching(sigma, self.phi, self.w))
