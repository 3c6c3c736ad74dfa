"""Exact offline segmentation of recorded sessions.

- ``BayesianBinning``: Endres et al. (2011)'s prior (M uniform on 0..M_max, placements equally likely), exact by
  sum-product over (segment end, boundary count).
- ``RenewalSmoother``: the online engine's constant-hazard renewal prior, Fearnhead (2006) forward-backward;
  equals the online engine's lag-D boundary probabilities for D >= T.

Both see the data only through the observation model's ``segment_loglik_table`` (see ``table``); the
recursions themselves are in ``chain_dp`` as functions of that table.
"""
from actseg.service.offline.binning import BayesianBinning, BinningResult, fit_table
from actseg.service.offline.renewal import RenewalResult, RenewalSmoother, fit_renewal_table

__all__ = ["BayesianBinning", "BinningResult", "RenewalSmoother", "RenewalResult", "fit_table",
           "fit_renewal_table"]
