"""Theorem 1 (paper Sec. 3.3, appendix A) on random discrete MDPs: environment families,
ideal ER / EL learners, the theorem's bounds and sweeps over |E|, |S||A|, diversity and
in-weights error (docs/theory.md). Stack: mdp -> learners -> bounds -> sweeps -> plots, cli;
bounds -> exact (exact two-env errors, the counter-examples to the ER bound); trained models
against the ideal learners: mode -> mode_report, mode_cli (docs/theory-mode.md)."""

from l2world.theory.bounds import (Constants, best_match, crossing, el_bound, el_min_t,
                                   er_bound, family_constants, violations)
from l2world.theory.learners import (el_counts, er_argmax, er_bayes, imperfect_models,
                                     log_likelihoods, posterior, recognise)
from l2world.theory.mdp import (Family, FamilySpec, context_counts, env_id, make_family,
                                sample_context, sample_counts, sample_trajectories,
                                tv_per_query)

__all__ = ["Constants", "Family", "FamilySpec", "best_match", "context_counts", "crossing",
           "el_bound", "el_counts", "el_min_t", "env_id", "er_argmax", "er_bayes", "er_bound",
           "family_constants", "imperfect_models", "log_likelihoods", "make_family",
           "posterior", "recognise", "sample_context", "sample_counts",
           "sample_trajectories", "tv_per_query", "violations"]
