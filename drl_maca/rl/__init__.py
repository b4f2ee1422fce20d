"""Learning: the paper's networks, observation normaliser, model files, inference, PPO.

Import the submodules directly (``from drl_maca.rl.network import PolicyNet``); this package
module stays import-light so that ``drl-maca`` commands start fast.

* :mod:`drl_maca.rl.network` -- ``PolicyNet``, ``ValueNet``, ``log_prob``, ``entropy``
* :mod:`drl_maca.rl.normalizer` -- ``ObsNormalizer`` (running mean/std)
* :mod:`drl_maca.rl.model_io` -- ``save_model``, ``load_model``, ``model_exists``,
  ``ModelFormatError``, ``LoadedModel`` (format ``drl_maca.model/1``)
* :mod:`drl_maca.rl.policy` -- ``LearnedPolicy`` (torch / torchscript / ONNX Runtime backends)
* :mod:`drl_maca.rl.export` -- ``drl-maca export-onnx``
"""
