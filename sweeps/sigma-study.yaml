# The random-road study (nominal CLF-QP controller behind DO-CBF and DOp-CBF) for several
# sigma values and both presets, three road seeds each.
# dopcbf sweep sweeps/sigma-study.yaml [--ray [--address auto]]
name: sigma-study
kind: study
params: {roads: 100, horizon_s: 100.0, dt: 0.01}
grid:
  gains: [{sigma: 1.0}, {sigma: 5.0}, {sigma: 25.0}]
  preset: [paper, certified]
  seed: [0, 1, 2]
group_by: [gains, preset]
