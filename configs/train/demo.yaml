# The short training of `keyshot demo` (about a minute on 2 cores once its datasets are built): the default
# recipe (configs/train/policy.yaml) on fewer, shorter sequences and epochs. Good enough to show the whole
# path (teacher labels, DAgger, learning curve, export, capture); train with policy.yaml for a real policy.
seed: 0
threads: 1
teacher: {}
data:
  train:
    - {synth: configs/synth/handheld.yaml, seeds: [1, 2, 3], frames: 300}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [1], start_s: [0.0], duration_s: 30.0}
  val:
    - {synth: configs/synth/handheld.yaml, seeds: [50], frames: 200}
  test:
    - {synth: configs/synth/handheld.yaml, seeds: [100], frames: 300}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [100], start_s: [120.0], duration_s: 20.0}
  depth_scale: 4
  test_depth_scale: 1
  cache_dir: out/policy_cache
  batch_size: 64
model: {hidden_size: 32, head_size: 32}
optim: {lr: 0.003, weight_decay: 0.0001, pos_weight: null, pos_weight_power: 0.5}
dagger: {rounds: 1, first_epoch: 8, every_epochs: 4, threshold: 0.5}
trainer:
  accelerator: cpu
  devices: 1
  strategy: auto
  precision: 32-true
  max_epochs: 12
  log_every_n_steps: 5
  gradient_clip_val: 1.0
  deterministic: true
evaluation: {tolerance: 2, threshold: 0.5}
