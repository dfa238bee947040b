# @package demos
# The demonstrations every recipe trains from (recipes' defaults lists include this file).
name: ${task.name}         # shipped set name or a folder written by save_demonstrations
num_transitions: null      # first-N transitions (Walker2d 1k–2.5k study)
num_episodes: ${oc.select:task.demo_episodes,null}   # first-N episodes; the task preset's default
subsample: ${oc.select:task.demo_subsample,null}   # keep 1 transition in every k of each episode, random offset
                           # per episode; the task preset's default
                           # (GAIL's protocol: starves behaviour cloning, same state-action distribution)
subsample_seed: 0
coverage: null             # maze sets: keep the episodes of this fraction of start/goal scenarios (Table 4)
coverage_seed: 0
fraction: null             # keep a random share of the transitions left (applied last; the authors' traj-frac)
fraction_seed: 0           # seed of that draw (protocol=paper: the run's seed, as the authors' loader)
