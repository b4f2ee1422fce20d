"""Evaluation of Long et al. (ICRA 2018), Sec. V: the paper's metrics, the baselines, reports.

Modules (imported on use; importing ``drl_maca.eval`` itself is cheap):

* :mod:`~drl_maca.eval.metrics` -- success rate, extra time, extra distance, average speed.
* :mod:`~drl_maca.eval.nh_orca` -- NH-ORCA (Alonso-Mora et al. 2013) on pyrvo (RVO2).
* :mod:`~drl_maca.eval.policies` -- one ``Controller`` interface: learned policy, NH-ORCA,
  holonomic ORCA, go-straight.
* :mod:`~drl_maca.eval.runner` -- seeded episodes and repeats, worker processes.
* :mod:`~drl_maca.eval.report` -- markdown tables (the paper's Table II layout and numbers).
* :mod:`~drl_maca.eval.cli` -- ``drl-maca eval``.
"""

__all__ = ["metrics", "nh_orca", "policies", "runner", "report", "cli"]
