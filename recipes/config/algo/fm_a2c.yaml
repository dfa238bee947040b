# @package _global_
# FM-A2C: pathwise actor-critic through the Euler solver (Eq. 23–24), FMA2CLoss.
algorithm: fm_a2c
