robot: digit
grid:
  step_length:
    linspace: [0.15, 0.45, 11]
  speed:
    linspace: [0.3, 1.0, 11]
  step_width:
    linspace: [0.15, 0.25, 11]
targets: {clearance: 0.05}
collocation: {intervals: 10, scheme: hermite_simpson, degree: 5, hessian_chunk: 24}
cost: torque
limits:
  torque_scale: 1.0
  foot_gap: 0.1
  touchdown_speed: null
  step_time: [0.1, 2.0]
friction: 0.7
solver: {backend: jax, tol: 0.0001, max_iter: 500, objective_scale: 1000.0, polish: true,
  inertia: curvature, stream: true}
chunk: 666
devices: all
warm_start: {mode: generic}
output: /work/main/runs/lib
