# BVH files written by torchcap (torchcap.io.bvh.write_bvh, e.g. a run's motion.bvh)
# -> torchcap's 16 joints, for retargeting them back (torchcap synth --bvh FILE --bvh-map this).
# Schema: torchcap/motion/retarget.py (the same as bvh_cmu.yaml). The writer names the BVH
# joints after torchcap's and closes each leaf with an End Site, read as <joint>_end.
format: torchcap-bvh-mapping
version: 1

joints:
  pelvis: pelvis
  spine: spine
  neck: neck
  head: head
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

# End sites: the crown above the head, the fingertips along the forearms, the toes
# (forward and down from the ankles); see write_bvh for their lengths.
tips:
  head: head_end
  left_wrist: left_wrist_end
  right_wrist: right_wrist_end
  left_ankle: left_ankle_end
  right_ankle: right_ankle_end
