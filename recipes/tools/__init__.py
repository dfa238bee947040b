"""The tools around the recipes: RL experts on the true reward (``train_expert.py``,
``select_expert.py``, ``export_suboptimal_experts.py``, ``eval_expert.py``), demonstrations
(``collect_demos.py``) and the evaluation of an exported student (``evaluate.py``). Installed as
``torchrl_fmirl.recipes.tools``; commands ``fmirl-train-expert``, ``fmirl-select-expert``,
``fmirl-export-suboptimal-experts``, ``fmirl-eval-expert``, ``fmirl-collect-demos``, ``fmirl-evaluate``.
"""
