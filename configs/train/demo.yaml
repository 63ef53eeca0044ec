# The short training of `keyshot demo` (about a minute on 2 cores once its datasets are built): the default
# recipe (configs/train/policy.yaml) on fewer, shorter sequences and epochs. Good enough to show the whole
# path (teacher labels, DAgger, learning curve, export, capture); train with policy.yaml for a real policy.
# Only what differs from the defaults of training/config.py is written here.
data:
  train:
    - {synth: configs/synth/handheld.yaml, seeds: [1, 2, 3], frames: 300}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [1], start_s: [0.0], duration_s: 30.0}
  val:
    - {synth: configs/synth/handheld.yaml, seeds: [50], frames: 200}
  test:
    - {synth: configs/synth/handheld.yaml, seeds: [100], frames: 300}
    - {synth: configs/synth/euroc_mh01.yaml, seeds: [100], start_s: [120.0], duration_s: 20.0}
dagger: {rounds: 1, first_epoch: 8, every_epochs: 4}
trainer: {max_epochs: 12}
