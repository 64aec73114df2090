# Normalisation statistics used when no checkpoint provides them (the seeded model from config).
# Per layout block: q01 / q99 (scalar for every dim, or one value per dim). Model space is [-1, 1]:
#   s_norm = (s - q01) / (q99 - q01 + 1e-6) * 2 - 1 ;  raw = (a + 1) / 2 * (q99 - q01 + 1e-6) + q01
# A trained checkpoint carries its own statistics (computed from its training data) and wins.
# Units: joints rad, translations m, forces N / N m.
state:
  left_arm_joints: {q01: -2.0, q99: 2.0}
  right_arm_joints: {q01: -2.0, q99: 2.0}
  left_hand_joints: {q01: 0.0, q99: 1.5}
  right_hand_joints: {q01: 0.0, q99: 1.5}
  # row-major 4x4 in the base frame; the bottom row has zero spread
  left_ee_pose:
    q01: [-1, -1, -1, -0.2, -1, -1, -1, -0.6, -1, -1, -1, 0.0, 0, 0, 0, 1]
    q99: [1, 1, 1, 0.8, 1, 1, 1, 0.6, 1, 1, 1, 0.8, 0, 0, 0, 1]
  right_ee_pose:
    q01: [-1, -1, -1, -0.2, -1, -1, -1, -0.6, -1, -1, -1, 0.0, 0, 0, 0, 1]
    q99: [1, 1, 1, 0.8, 1, 1, 1, 0.6, 1, 1, 1, 0.8, 0, 0, 0, 1]
action:
  force: {q01: -5.0, q99: 5.0}
  arm_joints: {q01: -2.0, q99: 2.0}
  hand_targets: {q01: 0.0, q99: 1.5}
  # rel9 = xyz (m) + 6D rotation (first, second column of R); centred on the identity
  left_rel_pose:
    q01: [-0.05, -0.05, -0.05, 0.95, -0.05, -0.05, -0.05, 0.95, -0.05]
    q99: [0.05, 0.05, 0.05, 1.0, 0.05, 0.05, 0.05, 1.0, 0.05]
  right_rel_pose:
    q01: [-0.05, -0.05, -0.05, 0.95, -0.05, -0.05, -0.05, 0.95, -0.05]
    q99: [0.05, 0.05, 0.05, 1.0, 0.05, 0.05, 0.05, 1.0, 0.05]
  state: same_as_state
# Hand pose for the tactile compressor: the 22 hand joints, z-scored with shared stats.
hand_pose: {mean: 0.75, std: 0.4}
