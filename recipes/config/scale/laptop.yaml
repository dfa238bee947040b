# @package _global_
# The default: each task preset's own frame budget and env count (a 2-core CPU).
