# @package _global_
# FM-PPO: PPO-clip with the FM policy's log-density (Eq. 21, Hutchinson trace), FMPPOLoss.
algorithm: fm_ppo
