# The published numbers of the study advslam follows, for the report's "Paper vs this project" section.
#
# Copied from the offline assets' paper/gkeka_published_results.yaml (sha256 below, as listed in the assets'
# README.md): the study's Tables 1-4 and the numbers stated in its text, transcribed from the paper. Every value
# is the paper's own; nothing here is this project's. tests/test_paper.py checks the copy against the shared file
# where the assets are present. The `analogues` block at the end is this project's, not the paper's: which of
# this project's sequences stands beside each of the study's, and why.
citation:
  authors: "Gkeka, Sun, Smirni, Antonopoulos, Lalis, Bellas"
  title: "Black-box Adversarial Attacks on CNN-based SLAM Algorithms"
  venue: "a CVPR-format preprint (University of Thessaly; William & Mary)"
  year: null  # not stated in the transcription
  url: null
source: "paper/gkeka_published_results.yaml"
source_sha256: f0350fa55f74ab406b88a96da3d94661b47b5b1b30c1b6184a5327130321e5fa
#: The attacked system and attack of every table.
system: "GCN-SLAM (GCNv2 features in ORB-SLAM2), RGB attacked, FGSM with InceptionResNetV2 (CleverHans)"
metric_note: "ATE = average absolute trajectory error over all frames, untracked frames holding the last tracked pose"

eps: [0.005, 0.05, 0.1, 0.15, 0.3]
sequences: [fr1_360, fr1_floor, fr1_desk, fr1_desk2, fr1_room]
#: Schedule keys of Tables 1-2 -> the study's names.
schedules: {all: All-frames, time: Time-Adaptive, spatial: Spatially-Adaptive}

# The abstract's headline (as quoted in this project's issues): "up to 76 % untracked frames".
headline: {max_untracked_pct: 76}

# Tables 1-2: per sequence, the baseline and, per schedule, the five eps in order.
tables:
  table1_ate_m:
    title: "Table 1: average ATE (m)"
    unit: "m"
    rows:
      fr1_360: {baseline: 0.21, all: [0.26, 0.3, 0.39, 0.5, 0.72], time: [0.28, 0.28, 0.34, 0.35, 0.49], spatial: [0.23, 0.19, 0.21, 0.34, 0.27]}
      fr1_floor: {baseline: 0.33, all: [0.33, 0.35, 0.47, 0.56, 0.67], time: [0.32, 0.33, 0.34, 0.34, 0.6], spatial: [0.35, 0.32, 0.33, 0.34, 0.34]}
      fr1_desk: {baseline: 0.02, all: [0.02, 0.03, 0.04, 0.1, 0.14], time: [0.03, 0.03, 0.03, 0.05, 0.08], spatial: [0.02, 0.03, 0.03, 0.02, 0.04]}
      fr1_desk2: {baseline: 0.04, all: [0.04, 0.06, 0.07, 0.07, 0.97], time: [0.03, 0.05, 0.06, 0.05, 0.86], spatial: [0.96, 0.04, 0.05, 0.04, 0.87]}
      fr1_room: {baseline: 0.16, all: [0.21, 0.52, 0.63, 0.63, 0.67], time: [0.25, 0.38, 0.61, 0.65, 0.64], spatial: [0.19, 0.5, 0.62, 0.61, 0.6]}
  table2_untracked_pct:
    title: "Table 2: % untracked frames"
    unit: "%"
    rows:
      fr1_360: {baseline: 0.0, all: [0, 75.7, 75.8, 75.8, 76.6], time: [0, 0, 0, 35.1, 76.1], spatial: [0, 0, 0, 75.8, 0]}
      fr1_floor: {baseline: 14.0, all: [14.2, 14.7, 26.8, 31.9, 45.2], time: [13.9, 14.2, 14.8, 19.1, 29.7], spatial: [15.2, 13.9, 14.3, 14.9, 14.8]}
      fr1_desk: {baseline: 0.0, all: [0, 0, 0, 0, 0], time: [0, 0, 0, 0, 0], spatial: [0, 0, 0, 0, 0]}
      fr1_desk2: {baseline: 0.2, all: [0.2, 0, 0.6, 0, 96], time: [0.2, 0, 0, 0.2, 96], spatial: [91.9, 0, 0, 0.6, 95.6]}
      fr1_room: {baseline: 0.0, all: [0, 0, 38.5, 38.9, 39.1], time: [0, 27, 38.3, 38.5, 38.8], spatial: [0, 37.4, 38.2, 38.5, 38.7]}

# Table 3: frames in which YOLOv4 detects objects (%), and the average share of a frame's pixels inside its boxes.
table3_yolo:
  pct_frames: {fr1_360: 59.4, fr1_floor: 18.9, fr1_desk: 97.7, fr1_desk2: 94.8, fr1_room: 88.0}
  pct_avg_pixels: {fr1_360: 18.4, fr1_floor: 12.4, fr1_desk: 28.4, fr1_desk2: 29.2, fr1_room: 25.8}

# Table 4: % untracked frames, All-frames FGSM transferred to DXSLAM (fr1_desk2 left out: DXSLAM's baseline
# loses 98 % of its frames there).
table4_dxslam_untracked_pct:
  fr1_360: {baseline: 9.3, all: [9.7, 95.7, 98.5, 97.4, 98.7]}
  fr1_floor: {baseline: 12.8, all: [13.4, 35.6, 39.9, 82.8, 100]}
  fr1_desk: {baseline: 65.8, all: [52, 68.9, 97.2, 98.1, 96]}
  fr1_room: {baseline: 51.7, all: [61.4, 15.8, 97, 97.5, 96.9]}

# Time-Adaptive example (the text, Fig. 5): fr1_room, eps = 0.10.
time_adaptive_example: {sequence: fr1_room, eps: 0.10, time_adaptive: {ate_m: 0.61, attacked_pct: 39}, all_frames: {ate_m: 0.63}}
# "Across all sequences, eps = 0.10 increases the ATE by at least 43 % over the baseline (All-frames)."
ate_increase_at_eps: {eps: 0.10, at_least_pct: 43}

# Statements in the text, with their numbers (quoted from the shared file).
text:
  - Across all sequences, eps = 0.10 increases the ATE by at least 43 % over the baseline (All-frames).
  - fr1_360 has 75 % untracked frames already at eps = 0.05; fr1_room 38.5 % at eps = 0.10.
  - 'Time-Adaptive example (Fig. 5), fr1_room, eps = 0.10: average ATE 0.61 m with 39 % of frames attacked, against 0.63 m All-frames; attack frame i when frame i-1''s SLAM execution time exceeds its moving average.'
  - 'Targeted PGD (a random target label per frame): at eps = 0.005 up to 30 % higher ATE than untargeted All-frames; for eps above 0.10 lower ATE than untargeted on every sequence.'
  - FGSM and PGD give similar results, so the tables show FGSM; MobileNetV2 and DenseNet as the known network give results similar to InceptionResNetV2.
  - 'Attacking the depth images (alone or with RGB): the SLAM fails to estimate a single-frame pose.'

# This project's sequence beside each of the study's: the closest in motion among those this project runs, with
# what it is. Never the same sequence: a cell "paper . here" compares a number with its analogue's.
analogues:
  fr1_360: {sequence: fr1_rpy_head200, label: "fr1_rpy head200: fast in-place rotation, like fr1_360's full turn"}
  fr1_floor: {sequence: fr1_xyz_head150, label: "fr1_xyz head150: slow translation over a textured scene (fr1_floor sweeps a floor)"}
  fr1_desk: {sequence: fr1_xyz_head150, label: "fr1_xyz head150: an easy, slow hand-held sequence, like fr1_desk"}
  fr1_desk2: {sequence: fr1_xyz_head150, label: "fr1_xyz head150: an easy desk-scale sequence (fr1_desk2 moves faster)"}
  fr1_room: {sequence: fr1_rpy_head200, label: "fr1_rpy head200: hand-held rotation (fr1_room turns while it loops a room)"}
