# @package _global_
# FM-IRL: flow-matching discriminator + the FM regularizer (the profile sets β).
algorithm: fmirl
discriminator:
  kind: fm
