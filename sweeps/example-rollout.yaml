# A small sweep: built-in agents behind each safety layer, three seeds each.
# dopcbf sweep sweeps/example-rollout.yaml [--ray [--address auto]]
name: example-rollout
kind: rollout
params:
  roads: 20
  env: {road: random}
grid:
  layer: [none, cbf, docbf, dopcbf]
  policy: [random, full_throttle]
  seed: [0, 1, 2]
group_by: [layer, policy]
