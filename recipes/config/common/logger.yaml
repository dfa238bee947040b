# @package logger
# The run's logger, for every recipe (each sets its own logger.exp_name).
backend: csv               # csv | wandb | tensorboard | (empty: none); files under the run dir
project: torchrl_fmirl
mode: auto                 # wandb: auto (WANDB_MODE, else online if logged in, else offline) | online | offline | disabled
group: null                # wandb run group (e.g. one per sweep)
tags: []                   # wandb run tags
