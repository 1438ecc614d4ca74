# @package _global_
# The paper's comparison: m6, m12, m15 on the same survey flight with a tactical IMU.
#   insim                      (this is the default)
#   insim seeds=100            (the full study; ~5 min on 2 cores)
name: paper
models: [m6, m12, m15]
compare: [[m12, m6], [m15, m12], [m15, m6]]
