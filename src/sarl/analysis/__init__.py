"""The latent-space analysis of ``sarl tsne``: how background-invariant a run's encoder is.

It runs a run's policy in its environment and its encoder on what it saw, and sits between the
learner's modules (``build``, ``evaluation``, ``envs``) and the commands; ``sarl report`` reads
only what it writes (a run's invariance.json), never this package.

* :mod:`sarl.analysis.invariance`: the invariance score and the linear probe, from arrays.
* :mod:`sarl.analysis.collect`: the states a policy visits and their views over several unseen
  backgrounds; the states file that keeps them.
* :mod:`sarl.analysis.controls`: the known-answer controls (a random encoder, masked views,
  clean renders).
* :mod:`sarl.analysis.embedding`: the t-SNE embedding of a run's latents.
* :mod:`sarl.analysis.run`: :func:`analyse_runs`, the one entry, and its typed result
  (:class:`Analysis`, :class:`RunAnalysis`).
"""

from __future__ import annotations

from sarl.analysis.run import Analysis, AnalysisOptions, RunAnalysis, analyse_runs

__all__ = ["Analysis", "AnalysisOptions", "RunAnalysis", "analyse_runs"]
