robot: digit
grid:
  step_length:
    linspace: [0.15, 0.45, 11]
  speed:
    linspace: [0.3, 1.0, 11]
targets: {step_width: 0.20012624108946958, clearance: 0.05}
collocation: {intervals: 10, scheme: hermite_simpson, degree: 5, hessian_chunk: 16}
cost: torque
limits: {torque_scale: 1.0}
friction: 0.7
solver: {backend: jax, tol: 0.0001, max_iter: 500, polish: true}
chunk: 11
devices: all
warm_start: {mode: generic}
output: /work/main/runs/digit_forward
