"""The energy terms of the phases the models combine: soft phases and the stiff phase.

A phase is a mixin giving ``f, f', f''`` (per principal stretch) and ``g, g', g''`` (of ``J``), and
exact divided forms where it has them: the fixed co-rotated and Stable Neo-Hookean soft phases, and the
stiff phase (a C² :func:`~skinsim.materials.base.hinge` past the stretch and volume thresholds) that a
biphasic model stacks on its soft phase.
"""

import numpy as np

from .base import MaterialError, _divided_difference, _safe_denominator, hinge


# -------------------------------------------------------------------- phases
class _CorotatedPhase:
    """Fixed co-rotated soft phase (Stomakhin et al. 2012): ``f = μ (σ − 1)²``, ``g = λ/2 (J − 1)²``."""

    def _f(self, s):
        return self.mu * (s - 1.0) ** 2

    def _df(self, s):
        return 2.0 * self.mu * (s - 1.0)

    def _d2f(self, s):
        return np.full_like(s, 2.0 * self.mu)

    def _g(self, J):
        return 0.5 * self.lam * (J - 1.0) ** 2

    def _dg(self, J):
        return self.lam * (J - 1.0)

    def _d2g(self, J):
        return np.full_like(J, self.lam)

    def _df_difference(self, a, b):
        return np.full_like(a, 2.0 * self.mu)

    def _df_sum(self, a, b):
        return 2.0 * self.mu - 4.0 * self.mu / _safe_denominator(a + b)


class _StableNeoHookeanPhase:
    """Stable Neo-Hookean soft phase (Smith, de Goes, Kim 2018), shifted so that ``Ψ(I) = 0``.

    ``f = μ/2 (σ² − 1)``, ``g = λ'/2 ((J − α)² − (1 − α)²)``, ``λ' = λ + μ``, ``α = 1 + μ/λ'``.
    """

    @property
    def _lam_snh(self):
        return self.lam + self.mu

    @property
    def _alpha(self):
        return 1.0 + self.mu / self._lam_snh

    def _f(self, s):
        return 0.5 * self.mu * (s * s - 1.0)

    def _df(self, s):
        return self.mu * s

    def _d2f(self, s):
        return np.full_like(s, self.mu)

    def _g(self, J):
        lam, alpha = self._lam_snh, self._alpha
        return 0.5 * lam * ((J - alpha) ** 2 - (1.0 - alpha) ** 2)

    def _dg(self, J):
        return self._lam_snh * (J - self._alpha)

    def _d2g(self, J):
        return np.full_like(J, self._lam_snh)

    def _df_difference(self, a, b):
        return np.full_like(a, self.mu)

    def _df_sum(self, a, b):
        return np.full_like(a, self.mu)




class _StiffPhase:
    """Stiff phase on top of a soft phase: ``+ μb h(|σi − 1| − εc)`` per stretch, ``+ κb h(|J − 1| − jc)``.

    ``μb = stiffening μ``, ``κb = (volume_stiffening if not None else stiffening) λ``.
    """

    @property
    def mu_b(self):
        """Stiff-phase shear modulus ``μb = stiffening μ`` (Pa; N/m for membranes)."""
        return self.stiffening * self.mu

    @property
    def kappa_b(self):
        """Stiff-phase volumetric modulus ``κb = volume_stiffening λ`` (Pa; N/m for membranes)."""
        ratio = self.stiffening if self.volume_stiffening is None else self.volume_stiffening
        return ratio * self.lam

    def _check_parameters(self):
        super()._check_parameters()
        if self.kappa_b < 0:
            raise MaterialError(
                f"{type(self).__name__}: volume_stiffening (or stiffening when it is None) times "
                f"lam = {self.lam!r} gives a negative kappa_b; with poisson_ratio < 0 pass "
                f"volume_stiffening=0")

    def stretch_excess(self, S):
        """How far each principal strain is past the stretch threshold: ``|σi − 1| − εc`` (dimensionless).

        Negative below the threshold (the soft phase); the stiff phase acts where it is > 0.
        ``S`` (dim, ...) principal stretches; returns the same shape.
        """
        return np.abs(S - 1.0) - self.stretch_threshold

    def volume_excess(self, J):
        """``|J − 1| − jc``: how far the volume (area) strain is past its threshold; shape of ``J``."""
        return np.abs(J - 1.0) - self.volume_threshold

    # stiff terms alone (so the divided forms can reuse the soft phase's exact ones)
    def _stiff_df(self, s):
        return self.mu_b * hinge(self.stretch_excess(s), self.transition_width, 1) * np.sign(s - 1.0)

    def _stiff_d2f(self, s):
        return self.mu_b * hinge(self.stretch_excess(s), self.transition_width, 2)

    def _f(self, s):
        return super()._f(s) + self.mu_b * hinge(self.stretch_excess(s), self.transition_width)

    def _df(self, s):
        return super()._df(s) + self._stiff_df(s)

    def _d2f(self, s):
        return super()._d2f(s) + self._stiff_d2f(s)

    def _g(self, J):
        return super()._g(J) + self.kappa_b * hinge(self.volume_excess(J), self.transition_width)

    def _dg(self, J):
        return super()._dg(J) + self.kappa_b * hinge(self.volume_excess(J), self.transition_width, 1) \
            * np.sign(J - 1.0)

    def _d2g(self, J):
        return super()._d2g(J) + self.kappa_b * hinge(self.volume_excess(J), self.transition_width, 2)

    def _df_difference(self, a, b):
        return super()._df_difference(a, b) + _divided_difference(
            self._stiff_df, self._stiff_d2f, a, b)

    def _df_sum(self, a, b):
        return super()._df_sum(a, b) + (self._stiff_df(a) + self._stiff_df(b)) / _safe_denominator(a + b)
