# @package _global_
# FPO (McAllister et al. 2025): PPO-clip with ratio exp(L_CFM_old − L_CFM_new), same (ε, t); FPOLoss.
algorithm: fpo
