# Hydra configs of the recipes. A package (this file) because Hydra reads the installed copy as
# pkg://torchrl_fmirl.recipes/config, and a config package needs an __init__.py.
