# @package _global_
# The authors' data regime: each task's demonstration amount from their public run configs
# (configs/<task>/faopd.yaml: traj-load-path, traj-frac), cut from the shipped sets as their loader
# cuts a file (traj-frac: a random share of its transitions, drawn with the run's seed), and from
# sets whose actions were drawn as theirs were (sampled from the SAC experts' TanhNormal), read from the task preset's
# `paper_protocol:` section; the source of each value is in docs/equations.md ("Protocol").
# The protocol is the data only, so that ours vs paper compares data regimes at one set of method
# settings; the authors' per-task method settings are profile=reference_code (disc-lr, reward type,
# regirl-num-gen: task.reference_code) and scale=paper (envs x num-steps, frames: task.paper_scale).
#   python recipes/fmirl_ppo.py task=walker2d protocol=paper collector.total_frames=1000000
#   python recipes/bc.py task=walker2d protocol=paper policy=fp     # the same demonstrations
protocol: paper
demos:
  name: ${oc.select:task.paper_protocol.demos,${task.name}}   # the set generated as theirs was
  num_episodes: ${oc.select:task.paper_protocol.demo_episodes,null}
  num_transitions: ${oc.select:task.paper_protocol.demo_transitions,null}
  coverage: ${oc.select:task.paper_protocol.coverage,null}
  fraction: ${oc.select:task.paper_protocol.fraction,null}
  fraction_seed: ${seed}     # their loader draws the kept share with the run's seed
  subsample: null            # no per-episode subsampling in their loader
