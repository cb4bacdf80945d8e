# torchcap pipeline parameters.
# Values marked (paper) follow MonoPerfCap (Xu et al., ACM TOG 2018); the others are
# torchcap defaults, documented in docs/conventions.md and tuned by later stages.
# Every key is checked: an unknown key is an error that lists the valid ones.
# Override any value on the command line with --set section.key=value.

camera:
  fov_deg: 55.0            # horizontal field of view when no --intrinsics are given

subject:                   # choosing and keeping the subject (--subject; stage 2)
  scan_frames: 90          # --subject auto scans this many opening frames ...
  scan_every: 15           # ... every 15th (the person detector on each)
  scan_turn_every: 6       # every 6th scan sample also searches the frame turned 90/180/270 deg
                           # (and every sample where nobody is found upright)
  check_every: 15          # while tracking, look for other people every 15 frames (every frame
                           # while one overlaps the subject)
  turn_every: 10           # while the subject is lost, search turned frames every 10 frames
                           # (and whenever nobody is found upright)
  max_appearance: 0.7      # largest Bhattacharyya distance of the torso colours from the
                           # subject's model that still counts as the subject
  appearance_rate: 0.05    # weight of each clean frame in the colour model's moving average
  motion_gate: 0.5         # a re-detection must lie within 0.5 ROI sizes of the predicted
  motion_growth: 0.05      # centre, + 0.05 per frame unseen ...
  reacquire_after: 15      # ... except after 15 frames unseen (left the frame and came back)
  focus_radius: 0.08       # while someone crosses the subject and the landmark model fails, try
                           # again on a crop greyed beyond 0.08 ROI sizes of the subject's last
                           # skeleton (0: off)

pose:                      # batch-based pose estimation (stage 3)
  window: 50               # |B| frames per batch (paper)
  overlap: 10              # frames shared by consecutive batches, blended linearly (paper)
  dct_k: 8                 # lowest DCT frequencies kept; the rest is penalised (paper)
  w3d: 1500.0              # weight of E3d (metres^2) against E2d (reference pixels^2): 2.6 cm ~ 1 px
  e3d_align: parts         # E3d translations: parts (torso + one per limb) or global (paper: one per frame)
  wd: 100.0                # weight of the DCT null-space penalty Ed
  lambda_t: 10.0           # Lambda for root translation rows of S_B (per metre)
  lambda_r: 10.0           # Lambda for root rotation rows
  lambda_theta: 1.0        # Lambda for joint-angle rows
  pck_threshold: 0.5       # a frame's 3D detection is used (w_f = 1) when PCK_f >= this
  pck_radius: 0.1          # PCK radius as a fraction of the 2D bounding-box height
  min_confidence: 0.3      # 2D joints below this confidence carry no data term
  huber_px: 10.0           # Huber threshold per joint: reference pixels in 2D, huber_px/sqrt(w3d) m in 3D (0 = off)
  swap_cost: 0.05          # cost of relabelling a limb pair left<->right in one frame (0 = never relabel)
  max_iterations: 30
  ftol: 1.0e-3             # stop a window when one step lowers its cost by less than this fraction

silhouette:                # GrabCut with motion cues (stage 4)
  bone_radius: 0.008       # skeleton mask R: bone radius, fraction of person height in pixels
  erode: 0.02              # erosion of M for T_f, fraction of person height in pixels
  dilate: 0.08             # dilation of M for T_ub (room for loose clothing), fraction of height
  gmm_components: 5        # colour GMM components, foreground and background (paper)
  iterations: 3            # GrabCut iterations
  smoothness: 50.0         # contrast-sensitive pairwise weight (GrabCut's gamma)
  motion_weight: 50.0      # pairwise weight of the temporal-gradient motion cue
  motion_threshold: 8.0    # temporal colour gradient below this (0-255 scale) counts as small
  person_prob_weight: 30.0 # unary -w log p from the detector's person probability (0 = off)
  max_crop_px: 540         # crops taller than this are segmented at this many rows, their outline
                           # cut again at full size (0 = never reduce)

refine:                    # silhouette pose refinement (stage 5, --stages ...,refine)
  icp_iterations: 3        # ICP rounds: render the outline, match it, solve (paper: re-render each round)
  max_iterations: 3        # LM iterations per ICP round
  ftol: 1.0e-3             # stop a round's solve when a step lowers the cost by less than this fraction
  normal_angle_deg: 20.0   # a silhouette point matches an outline vertex when their normals differ by less
  matcher: kdtree          # correspondence search: kdtree (scipy, per frame) or brute (exact, batched)
  max_distance: 0.06       # reject matches farther than this fraction of the person's height in pixels
  max_gap: 0.03            # outline vertices facing a gap of the model narrower than this fraction of its height take no match (0 = off)
  w_stab: 100.0            # weight of E_stab (metres^2, joints to the batch pose) against E_con (reference pixels^2)
  stab_depth: 0.4          # E_stab weight of a whole-body depth shift (1 = the paper's E_stab)
  stab_relative_depth: 1.0 # E_stab weight of each limb's and hip's depth relative to the root (1 = the paper's)
  stab_torso_depth: 0.1    # ... and of the spine's, neck's, head's and shoulders' (1 = the paper's): the outline shows a torso's lean
  stab_leg_depth: 1.0      # ... times stab_relative_depth on the knees and ankles (1: as the other limbs; 0.1 restores a walking leg's depth swing, but not under a skirt)
  wd: 0.0                  # weight of the DCT null-space penalty inside the pose windows (off: it flattens true motion)
  w_accel: 30.0            # weight of each parameter's acceleration (Lambda s per frame^2), inside the pose windows
  huber_px: 3.0            # Huber threshold of E_con, reference pixels of point-to-line distance
  inside_weight: 1.0       # E_con weight where the silhouette reaches beyond the model (< 1: clothing)
  min_matches: 30          # a frame with fewer matches keeps its batch pose (status few_matches)
  border_px: 2             # silhouette points this close to the image border are never matched
  render_scale: 0.35       # resolution of the coverage that picks the outline vertices
  max_outline: 300         # outline vertices per frame, thinned evenly (0 = all)
  edge_px: 4.0             # an outline vertex's own model edge lies within this (px); its offset moves its match (0 = off)
  max_shift_m: 0.3         # a frame whose joints move more than this (mean, metres; the depth shift aside) keeps its batch pose
  max_depth_change: 0.25   # ... as does a frame whose depth changes by more than this fraction
  resegment: true          # extract the silhouettes again from the refined pose (paper)

surface:                   # non-rigid surface refinement (stage 6, --stages ...,surface)
  num_nodes: 1000          # deformation graph nodes (about; on template vertices)
  placement: sample        # node placement: sample (evenly, farthest points) or decimate (fast-simplification)
  max_influences: 4        # graph nodes blended per vertex
  window: 10               # frames solved together (temporal term inside, warm start across windows)
  icp_iterations: 3        # ICP rounds: outline of the deformed surface, match, solve
  max_iterations: 4        # LM iterations per ICP round
  ftol: 1.0e-3             # stop a round's solve when a step lowers the cost by less than this fraction
  pcg_tol: 1.0e-2          # relative residual of each conjugate-gradient solve (inexact Newton steps)
  pcg_iterations: 10       # cap on conjugate-gradient iterations per LM step
  w_arap: 1.0e+4           # weight of E_arap (metres^2 per node) against E_con (reference pixels^2)
  w_temporal: 1.0e+5       # weight of node parameter changes between frames (radians^2, metres^2)
  w_anchor: 1.0e+3         # weight of node translations (metres^2): the template where nothing is seen
  huber_px: 3.0            # Huber threshold of E_con, reference pixels of point-to-line distance
  normal_angle_deg: 45.0   # a silhouette point matches an outline vertex when their normals differ by less
  max_distance: 0.02       # reject matches farther than this fraction of the person's height in pixels
  min_matches: 30          # a frame with fewer matches keeps the previous frame's graph
  border_px: 2             # silhouette points this close to the image border are never matched
  render_scale: 0.35       # resolution of the coverage that picks the outline vertices
  max_outline: 600         # outline vertices per frame, thinned evenly (0 = all)
  edge_px: 4.0             # an outline vertex's own model edge lies within this (px); its offset moves its match (0 = off)
  max_move_m: 0.3          # a frame whose surface moves a vertex more than this falls back (diverged)

solver:                    # Levenberg-Marquardt defaults of every stage (each sets its own
                           # iteration cap and cost tolerance, e.g. pose.max_iterations, pose.ftol)
  initial_damping: 1.0e-3  # starting damping lambda
  gtol: 1.0e-8             # stop on a gradient below this (cosine with the residual)
  xtol: 1.0e-8             # stop on relative step norm below this
  reference_px_per_m: 200.0  # a view finer than this many pixels per metre at the actor weighs its
                           # pixel residuals (E2d, E_con) as if seen at it, so the resolution does not
                           # change the fit (docs/conventions.md; 0: the video's own pixels)

export:                    # what fit hands over besides motion.npz (stage 7; docs/formats.md)
  morph_targets: 32        # capture.glb: the surface's offsets from the skinned mesh as this many
                           # morph targets (the mean offset + principal components)
  mesh_sequence: none      # meshes/frame_NNNNNN.ply|obj per frame (none, ply, obj; --mesh-sequence)
  usd: auto                # capture.usdc: auto (when usd-core is installed), true, false
  floor: true              # exports stand on the floor estimated from the feet (false: camera at
                           # the origin, only turned y up)

runtime:                   # how a run uses the machine
  frame_cache_mb: 2048     # decoded frames kept for the later passes over the input (MiB);
                           # a longer clip is decoded again on each pass (0 = always)
  threads: 0               # CPU threads of torch and onnxruntime (--threads); 0 = the cores this
                           # process may use, at most 4. Idle threads sleep (OMP_WAIT_POLICY=PASSIVE
                           # unless you set it; torchcap/threads.py)
  chunk_frames: 0          # split one clip into chunks of this many frames, each a task of its
                           # own (detection, pose windows, silhouettes, surface): 0 = one piece;
                           # with --ray-address 0 means 300. The same value here and on Ray gives
                           # the same answer (docs/scaling.md)
  chunk_overlap: 10        # frames a detection chunk starts before its own, to join the tracks
