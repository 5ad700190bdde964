# The first sweep: the planar five-link walker, 3 x 3 gaits (about 6 minutes on a busy 2-core CPU,
# most of it JIT compilation). Run: hzdjax sweep sweeps/quickstart.yaml
robot: fivelink
grid:                         # the Cartesian product, first axis slowest
  step_length: {linspace: [0.3, 0.5, 3]}    # m
  speed: {linspace: [0.5, 0.8, 3]}          # m/s
collocation: {intervals: 10, scheme: hermite_simpson, degree: 5}
cost: torque
solver: {backend: jax, tol: 1.0e-8, max_iter: 500}   # our batched solver; ipopt needs cyipopt
chunk: 9                      # the whole grid in one batched solve
warm_start: generic
output: runs/quickstart
