"""The recipes, installed as ``torchrl_fmirl.recipes`` (pyproject's ``package-dir`` maps this
folder there; their Hydra configs in ``config/`` are package data).

From a checkout they run as scripts, ``python recipes/fmirl_ppo.py ...``; after ``pip install``
as console commands: ``fmirl-ppo`` (fmirl_ppo.py), ``fmirl-sac`` (fmirl_sac.py), ``fmirl-bc``
(bc.py), ``fmirl-fm-policy`` (fm_policy_rl.py), and the tools in ``tools/`` as ``fmirl-train-expert``,
``fmirl-collect-demos``, ``fmirl-select-expert``, ``fmirl-export-suboptimal-experts``,
``fmirl-eval-expert``, ``fmirl-evaluate``. Each file's ``cli()`` is its command.
"""
