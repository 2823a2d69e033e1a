description: >
  The study's grid, offline: the shared 150 real frames of TUM fr1_xyz and the synthetic sequence, the study's
  five eps, three noise seeds. About 1.5 h on 2 cores with `--workers 2` (measured over interrupted runs
  that reused each other's cache, not in one go); `python benchmarks/attack_grid.py` fills much of its cache.
defaults:
  frames: 150
  features: xfeat
  resolution: native
  noise_seeds: [0, 1, 2]
jobs:
  - notebook: 00_quickstart
    parameters: {sequence: synthetic, frames: 120}
  - notebook: 01_perturbations
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.05, 0.15]}
  - notebook: 02_all_frames
    name: 02_all_frames_fr1_xyz_head150
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 02_all_frames
    name: 02_all_frames_synthetic
    parameters: {sequence: synthetic, eps_list: [0.005, 0.05, 0.1, 0.15, 0.3]}
  - notebook: 03_rate
    parameters: {sequence: fr1_xyz_head150}
  - notebook: 04_time_adaptive
    parameters: {sequence: fr1_xyz_head150}
  - notebook: 05_spatial
    name: 05_spatial_fr1_xyz_head150
    parameters: {sequence: fr1_xyz_head150}
  - notebook: 05_spatial
    name: 05_spatial_synthetic
    parameters: {sequence: synthetic}
  - notebook: 06_features
    parameters: {sequence: fr1_xyz_head150, frame_index: 30}
  - notebook: 07_targeted
    # PGD costs `steps` gradients a frame per eps: three budgets, 5 steps, surrogate at 224 px keep it ~15 min
    parameters: {sequence: fr1_xyz_head150, eps_list: [0.05, 0.15, 0.3], steps: 5, resolution: resize}
  - notebook: 08_depth
    parameters: {sequence: fr1_xyz_head150, eps: 0.05}
  - notebook: 09_transferability
    # 60 frames: ALIKED and DISK track at ~1.5 and ~0.7 frames/s on 2 cores
    parameters: {sequence: fr1_xyz_head150, frames: 60}
