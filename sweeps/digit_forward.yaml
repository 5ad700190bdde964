# Digit, forward walking: 11 x 11 gaits over step length and speed (step width nominal).
robot: digit
grid:
  step_length: {linspace: [0.15, 0.45, 11]}  # m
  speed: {linspace: [0.3, 1.0, 11]}          # m/s
collocation: {intervals: 10, scheme: hermite_simpson, degree: 5, hessian_chunk: 24}  # 24: faster on a GPU than the default 16
cost: torque
solver: {backend: jax, tol: 1.0e-4, max_iter: 500}   # optimality 1e-4 (as C-FROST); feasibility 1e-8
chunk: 121
warm_start: generic
output: runs/digit_forward
