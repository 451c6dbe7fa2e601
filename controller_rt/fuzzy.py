"""The fuzzy switching term of eqs 26-28: three sets on sigma, three output singletons.

Inputs N, ZE, P partition [-phi, phi] with triangles (N and P saturate beyond it); the rule
base of Table 1 maps N->P, ZE->ZE, P->N; outputs are singletons {+W, 0, -W}; eq 28 is the
centroid of the fired singletons. With these symmetric triangles it equals -W*sat(sigma/phi),
which a test checks; the inference is still done as written so other sets can be tried.
"""
from __future__ import annotations


class FuzzySwitching:
    def __init__(self, phi: float, w: float):
        self.phi, self.w = phi, w

    def memberships(self, sigma: float) -> tuple[float, float, float]:
        """Degrees of N, ZE, P for `sigma`."""
        s = sigma / self.phi
        neg = min(1.0, max(0.0, -s))
        pos = min(1.0, max(0.0, s))
        zero = max(0.0, 1.0 - abs(s))
        return neg, zero, pos

    def __call__(self, sigma: float) -> float:
        neg, zero, pos = self.memberships(sigma)
        # Table 1: N -> P (+W), ZE -> ZE (0), P -> N (-W); eq 28 centroid of singletons.
        return (self.w * neg + 0.0 * zero - self.w * pos) / (neg + zero + pos)
