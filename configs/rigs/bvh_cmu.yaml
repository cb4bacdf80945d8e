# CMU motion-capture BVH (the cgspeed / Bruce Hahne conversion: Hips, LeftHip, LeftKnee, ...)
# -> torchcap's 16 joints, for retargeting (torchcap synth --bvh). Schema: torchcap/motion/retarget.py.
# Joint sources: names of BVH joints, or <joint>_end for an End Site; a list is the mean.
# Retargeting matches bone *directions*, so the BVH's units and bone lengths do not matter.
format: torchcap-bvh-mapping
version: 1

joints:
  pelvis: Hips
  spine: [Chest, Chest2]       # torchcap's spine pivot sits half-way up the thorax
  neck: Neck                   # base of the neck, just above the shoulders
  head: Head                   # skull base
  left_shoulder: LeftShoulder  # gleno-humeral joint (the end of the collar bone)
  left_elbow: LeftElbow
  left_wrist: LeftWrist
  right_shoulder: RightShoulder
  right_elbow: RightElbow
  right_wrist: RightWrist
  left_hip: LeftHip            # femoral head (LHipJoint is the pelvis-to-hip bone)
  left_knee: LeftKnee
  left_ankle: LeftAnkle
  right_hip: RightHip
  right_knee: RightKnee
  right_ankle: RightAnkle

# Points beyond the end joints, giving the direction of the head, hands and feet
# (and so neck/head nod, wrist and ankle flexion).
tips:
  head: Head_end
  left_wrist: LFingers
  right_wrist: RFingers
  left_ankle: LeftToe
  right_ankle: RightToe
