# The one source of truth for every layout in dextacwam_ros: rates, image sizes, camera and finger
# order, joint names, the action and state vectors, and default topic names.
# Load it with `dextacwam_ros.layout.load_layout()`; never re-type these values as literals.
rate_hz: 30            # recording, control and executor rate
chunk_len: 54          # action steps per chunk (1.8 s at 30 Hz)

image:                 # what the model sees (cameras and tactile alike), height x width
  height: 192
  width: 256
tactile_native:        # native fingertip sensor image, mono8
  height: 240
  width: 320

cameras: [head, left_wrist, right_wrist]     # visual views, in model view order
hands: [left, right]                          # tactile views follow the visual views, in this order
fingers: [thumb, index, middle, ring, pinky]  # per hand; global finger index = hand * 5 + finger

# Joint names, by group. `prefix` + `count` expands to prefix1..prefixN; an explicit `names:` list
# overrides it (map your robot's names here).
joints:
  left_arm: {prefix: left_arm_joint_, count: 7}
  right_arm: {prefix: right_arm_joint_, count: 7}
  left_hand: {prefix: left_hand_joint_, count: 22}
  right_hand: {prefix: right_hand_joint_, count: 22}

# The model's action vector (bimanual, relative EE mode), in channel order.
# rel9 = xyz (m) + 6D rotation (first then second column of R), relative to the chunk's anchor pose.
action_layout:
  - {name: force, width: 60}           # 10 fingers x 6 (wrench), predicted only, never commanded
  - {name: arm_joints, width: 14}      # left arm 7 | right arm 7 target joints (not commanded: IK is on the robot)
  - {name: hand_targets, width: 44}    # left hand 22 | right hand 22 target joints
  - {name: left_rel_pose, width: 9}
  - {name: right_rel_pose, width: 9}
  - {name: state, width: 90}           # the state echo (training target only)

# The 90-D proprioceptive state, in order. EE poses are row-major 4x4 in the base frame.
state_layout:
  - {name: left_arm_joints, width: 7}
  - {name: right_arm_joints, width: 7}
  - {name: left_hand_joints, width: 22}
  - {name: right_hand_joints, width: 22}
  - {name: left_ee_pose, width: 16}
  - {name: right_ee_pose, width: 16}

# Default topic names (every node also takes them as parameters). {view}, {hand}, {finger} expand.
topics:
  camera_raw: /cameras/{view}/image_raw
  camera_compressed: /cameras/{view}/image_raw/compressed
  tactile_raw: /tactile/{hand}/{finger}/image_raw
  tactile_compressed: /tactile/{hand}/{finger}/image_raw/compressed
  fingertip_wrench: /tactile/{hand}/{finger}/wrench
  joint_states: /joint_states
  ee_pose: /{hand}_arm/ee_pose
  ee_command: /{hand}_arm/ee_command            # demonstration: commanded EE target (recorded)
  hand_command_recorded: /hands/joint_command_demo  # demonstration: hand joint command (recorded)
  vision: /dextacwam/vision/{view}
  tactile: /dextacwam/tactile/{hand}
  tactile_latent: /dextacwam/tactile_latent                     # both hands' latents of one capture, one message
  tactile_latent_request: /dextacwam/tactile_latent/request      # inference asks for fresh latents
  chunk_arms: /dextacwam/action_chunk
  chunk_hands: /dextacwam/action_chunk/hands
  chunk_forces: /dextacwam/action_chunk/forces
  predicted_tactile: /dextacwam/predicted_tactile/{hand}              # inference (optional): a compressed model's predicted hand images
  predicted_fingertip: /dextacwam/predicted_tactile/{hand}/{finger}   # ... an uncompressed model's, one per fingertip
  ee_target: /{hand}_arm/ee_target
  hand_joint_command: /hands/joint_command
  latency: /dextacwam/latency
  lockstep: /dextacwam/lockstep                                   # lock-step grants: how far sim_node may step (docs/sim.md)
  diagnostics: /diagnostics

# Frame names on the chunk message (MultiDOFJointTrajectory.joint_names).
ee_frames: {left: left_ee, right: right_ee}
base_frame: base_link
