# Mapping from BlazePose's 33 keypoints to torchcap's 16 joints (schema: torchcap/detect/mapping.py).
#
# Each joint is one keypoint, the mean of several ({mid: [A, B]}) or a weighted mean
# ({weighted: {A: 0.3, B: 0.7}}, weights normalised). The same weights combine the 2D
# positions (pixels) and the 3D world landmarks (metres); the 3D joints are then made
# root-relative by subtracting the pelvis.
format: torchcap-detector-mapping
version: 1
keypoints: blazepose_full

# Confidence of a joint: `min` of the visibility x presence of the keypoints it uses
# (a combination is only as reliable as its weakest keypoint), or their weighted `mean`.
confidence: min

joints:
  pelvis: {mid: [left_hip, right_hip]}
  # torchcap's spine joint sits at 70 % of body height, between the pelvis (55 %) and the
  # neck (84 %): 0.52 of the way from pelvis to neck (torchcap/rig/joints.py REST_PROPORTIONS),
  # so spine = 0.48 mid-hips + 0.52 mid-shoulders.
  spine: {weighted: {left_hip: 0.24, right_hip: 0.24, left_shoulder: 0.26, right_shoulder: 0.26}}
  neck: {mid: [left_shoulder, right_shoulder]}
  head: {mid: [left_ear, right_ear]}
  left_shoulder: left_shoulder
  left_elbow: left_elbow
  left_wrist: left_wrist
  right_shoulder: right_shoulder
  right_elbow: right_elbow
  right_wrist: right_wrist
  left_hip: left_hip
  left_knee: left_knee
  left_ankle: left_ankle
  right_hip: right_hip
  right_knee: right_knee
  right_ankle: right_ankle

# Where the joints above sit on torchcap's own skeleton (the fitting stages compare each
# detection with this combination of the skeleton's joints; unlisted joints are 1:1).
# BlazePose's hips and shoulders give a pelvis on the hip line and a neck on the shoulder
# line, while torchcap's pelvis sits above the hip joints and its neck above the shoulders.
model_joints:
  pelvis: {mid: [left_hip, right_hip]}
  spine: {weighted: {left_hip: 0.24, right_hip: 0.24, left_shoulder: 0.26, right_shoulder: 0.26}}
  neck: {mid: [left_shoulder, right_shoulder]}
