# Digit, the full library: 11 x 11 x 11 = 1,331 gaits over step length, speed and step width.
robot: digit
grid:
  step_length: {linspace: [0.15, 0.45, 11]}  # m
  speed: {linspace: [0.3, 1.0, 11]}          # m/s
  step_width: {linspace: [0.15, 0.25, 11]}   # m, lateral foot separation (nominal 0.200)
collocation: {intervals: 10, scheme: hermite_simpson, degree: 5, hessian_chunk: 24}  # 24: faster on a GPU than the default 16
cost: torque
solver: {backend: jax, tol: 1.0e-4, max_iter: 500}   # optimality 1e-4 (as C-FROST); feasibility 1e-8
chunk: 666   # streamed (solver.stream, the default): 666 slots kept full; ~46 GB on one GPU (H200 2026-12-24: 230.9 s)
warm_start: generic
output: runs/digit_library
