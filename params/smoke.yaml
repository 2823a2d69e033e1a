description: >
  Tiny run of every notebook for the tests (tests/test_notebooks.py): 24 synthetic frames, one eps, one noise
  seed, resize-mode surrogate, ORB front end where the front end does not matter.
defaults:
  sequence: synthetic
  frames: 24
  features: orb
  resolution: resize
  noise_seeds: [0]
jobs:
  - notebook: 00_quickstart
    parameters: {eps: 0.1}
  - notebook: 01_perturbations
    parameters: {frame_index: 3}
  - notebook: 02_all_frames
    parameters: {eps_list: [0.1], random_eps: [0.1], ransac_seeds: [0, 1]}
  - notebook: 03_rate
    parameters: {rates: ["1/2"]}
  - notebook: 04_time_adaptive
  - notebook: 05_spatial
  - notebook: 06_features
    parameters: {frame_index: 3}
  - notebook: 07_targeted
    parameters: {eps_list: [0.1], steps: 2, target_seeds: [0, 1]}
  - notebook: 08_depth
    parameters: {modalities: [depth], depth_sigmas: [2]}
  - notebook: 09_transferability
    parameters: {surrogates: [default, random], front_ends: [orb]}
  - notebook: 10_breakpoints
    # xfeat: the white box needs the front end's own network; 8 frames, one seed, a coarse search
    parameters: {sequence: synthetic, frames: 8, seeds: [0], profiles: [vo], front_ends: [xfeat], steps: 1,
                 rel_tol: 3.0}
  - notebook: 11_whitebox_transfer
    parameters: {sequence: synthetic, frames: 8, steps: 2, seeds: [0], ladder: ["fgsm mnv2"]}
  - notebook: 12_defenses
    # the randomised defense: the adaptive attacker's EOT path (BPDA and the others: tests/test_defenses.py)
    parameters: {sequence: synthetic, frames: 5, steps: 1, seeds: [0], defenses: ["noise:4"], eot: 2}
  - notebook: 13_blackbox
    # plumbing: XFeat's match loss against ORB (a black box), and a universal delta learned on 2 real frames of
    # fr1_xyz (the synthetic frames are its size), one step, one seed
    parameters: {sequence: synthetic, frames: 5, start: 0, steps: 1, seeds: [0], sources: [xfeat], targets: [orb],
                 universal_sources: [xfeat], universal_targets: [orb], universal_frames: 2, universal_steps: 1,
                 universal_batch: 2, query_targets: [orb], queries: 2}
  - notebook: 14_margin
    # plumbing: the base and one other budget, from two starts, one seed
    parameters: {frames: 5, starts: [0, 8], seeds: [0], features: orb, profiles: [orbslam2], top_ks: [1000, 250],
                 relocalization_off: false}
