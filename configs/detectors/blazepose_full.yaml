# Detector spec: BlazePose GHUM "full" landmark model with its person detector.
# Schema: torchcap/detect/spec.py. Copy this file to describe your own ONNX export
# (VNect, RTMPose, a lifted 3D model) and pass it as `torchcap detect --detector spec.yaml`.
format: torchcap-detector
version: 1
name: blazepose_full

# An installed model name (`torchcap models list`) or a path to an .onnx file,
# relative to this file.
model: pose_landmark_full

input:
  width: 256
  height: 256
  layout: NCHW          # NCHW | NHWC
  colour: RGB           # RGB | BGR
  range: [0.0, 1.0]     # pixel values 0 and 255 map to these, linearly
  tensor: 0             # input name or 0-based position
  # Crop pixel (u, v), integer, samples the image at c + R(theta) s ((u + offset)/256 - 0.5, ...),
  # bilinear, border replicate. MediaPipe uses offset 0; 0.5 shifts z and 3D by ~1 cm.
  sample_offset: 0.0
  # The model reports a feature at crop pixel u as x = u + 0.5 (its pixels span [u, u + 1]):
  # landmarks of a mirrored crop come out at 256 - x, not 255 - x (measured on Human3.6M and
  # jumping_jacks crops, mean 256.0). Positions are moved back by half a crop pixel.
  coordinate_offset: 0.5

# regression: landmarks only; heatmaps: argmax/soft-argmax of heatmaps only;
# both: regressed landmarks refined by the heatmaps (MediaPipe's refinement, ~3 px better).
decoding: both

outputs:
  landmarks:            # (N, 195) = 39 x (x, y, z, visibility, presence), crop pixels
    tensor: 0
    count: 39
    stride: 5
    fields: {x: 0, y: 1, z: 2, visibility: 3, presence: 4}
    units: crop_pixels
    visibility: sigmoid
    presence: sigmoid
  score:                # (N, 1), already a probability
    tensor: 1
    activation: none
  segmentation:         # (N, 1, 256, 256) logits, crop frame
    tensor: 2
    activation: sigmoid
    # Person-probability maps (only computed when asked for, e.g. by the silhouette stage) are
    # averaged over crops of 1, 0.85 and 0.7 times the tracked ROI and their mirror images:
    # 5 more model runs per frame, in one batch (+96 ms per frame on the 2-core CI machine, 1080p
    # jumping_jacks.mp4; set `scales: [1.0]` and `flip: false` to skip them). On DAVIS
    # dance-twirl the map > 0.5 scores IoU 0.858 against 0.843 for the tracked crop alone, and
    # the silhouettes 0.850 against 0.839 (bone_radius 0.012; tools/bench_segment.py, the latter
    # measured once).
    scales: [1.0, 0.85, 0.7]
    flip: true
  heatmaps:             # (N, 39, 64, 64) logits
    tensor: 3
    layout: NCHW
    activation: sigmoid
    method: refine      # 7x7 window around the regressed landmark, if its peak >= 0.5
    window: 7
    threshold: 0.5
    cell_offset: 0.0    # cell i sits at i / 64 across the crop
  world:                # (N, 117) = 39 x (x, y, z), metres, origin at mid-hip
    tensor: 4
    stride: 3
    units: m
    # x right, y down, z away from the camera (larger = farther), like the camera frame,
    # but in the crop's rotated frame: x, y are rotated back by the ROI angle.
    axes: [x, y, z]
    rotate_with_roi: true

# 33 keypoints; landmarks 33 (mid-hip) and 34 (scale/rotation point) drive the ROI,
# 35-38 are unused.
keypoints: [nose, left_eye_inner, left_eye, left_eye_outer, right_eye_inner, right_eye,
            right_eye_outer, left_ear, right_ear, mouth_left, mouth_right, left_shoulder,
            right_shoulder, left_elbow, right_elbow, left_wrist, right_wrist, left_pinky,
            right_pinky, left_index, right_index, left_thumb, right_thumb, left_hip, right_hip,
            left_knee, right_knee, left_ankle, right_ankle, left_heel, right_heel,
            left_foot_index, right_foot_index]

roi:
  tracking: auxiliary   # auxiliary: from landmarks C = center, S = scale_point; keypoints: their box
  center: 33
  scale_point: 34
  scale: 1.25           # side = 2 |S - C| * 1.25 (not the 1.5 of older MediaPipe graphs)
  min_score: 0.5        # below this pose score the person is re-detected

person_detector:        # or `blazepose` (these defaults), or null: start from the whole frame
  model: pose_detection
  input_size: 224       # letterboxed square, zero border
  range: [-1.0, 1.0]
  strides: [8, 16, 32, 32, 32]
  anchors_per_layer: 2  # 2 per cell on 28x28 and 14x14, 6 on 7x7 (three layers of stride 32)
  min_score: 0.5
  iou: 0.3              # weighted NMS
  score_clip: 100.0
  num_keypoints: 4      # 0 mid-hip, 1 full-body scale/rotation point, 2 mid-shoulder, 3 upper body
  center: 0
  scale_point: 1
  roi_scale: 1.25

mapping: blazepose_to_torchcap.yaml
