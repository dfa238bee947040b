# @package _global_
# The library's own data regime: each task preset's demonstration set as it is (its demo_episodes /
# demo_subsample; all shipped pairs where it sets none). protocol=paper: the authors' amounts.
protocol: ours
