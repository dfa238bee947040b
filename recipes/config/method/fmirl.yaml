# @package _global_
# FM-IRL: flow-matching discriminator + the FM regularizer (the profile sets β).
defaults:
  - override /discriminator: fm
algorithm: fmirl
