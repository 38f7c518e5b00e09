# Fusion-Poly tracker profile that reproduces the official code (bearsprogrammer/Fusion-Poly, high config).
# Same per-class values as config/nuscenes.yaml; only the behaviour switches differ. Every difference from
# nuscenes.yaml, its official counterpart and its measured effect: docs/official_profile.md.
# Use: fusion-poly replay BAGS --config official.yaml --out results.json
official:                  # behaviours of the official code
  fixed_dt: true           # dt = timing.compat_dt_async = 0.25 s at every tick, whatever the stamps
  sync_covariance: true    # P grows only at sync ticks, by the unscaled Q
  tick_records: true       # an async tick counts as one mid frame, a sync tick as none (not rate invariant)
  raw_birth_score: true    # a new track reports its raw 3D score
  integer_pixels: true     # every projected box (fusion, stage 3, async, coverage, GAAM) truncated to pixels

switches:                  # the paper's ablation, Exp0..Exp7
  use_async: true          # track camera-only (async) ticks: the 4 Hz camera stream
  facm: true               # three-stage frequency-aware cascade; off = one stage over all 3D detections
  fate: true               # score-based lifecycle (sigma, alpha, beta, theta_del); off = count-based (Poly-MOT)
  gaam: true               # geometry-aware alignment of mixed 3D+2D detections
  coverage: false          # a box no delivering camera can see is judged as LiDAR-only (*_uncovered below);
                           # off = the official rule: a missing 2D partner always counts against it

timing:
  q_reference_dt: 0.5      # Q is defined per 0.5 s keyframe step; with real dt it is scaled by dt / 0.5
  async_reference_dt: 0.25  # s; score decay, async evidence and the online average count time in these units
  max_dt: 2.0              # s; a longer gap is predicted with max_dt (counted)
  compat_dt_async: 0.25    # official fixed dt with async ticks tracked (high mode)
  compat_dt_sync: 0.5      # official fixed dt at 2 Hz (low mode)

gaam:
  state: xyz               # xyz (official default) | full: x, y, z, w, l, h, yaw (the paper's claim)
  max_nfev: 40             # residual evaluations of the batched solve (10 LM iterations for xyz)
  max_shift: 2.0           # m; a refinement moving the centre further is rejected and counted
  max_rel_size_change: 0.3 # full state: a size changing by more than this fraction is rejected
  solver: lm               # lm: our batched Levenberg-Marquardt | trf: scipy least_squares (slow)
  prior_sigma_position: 2.0  # m; Gaussian prior keeping the box near its LiDAR estimate (1 - IoU2D has unit scale)
  prior_sigma_size: 0.2    # relative to the LiDAR size
  prior_sigma_yaw: 0.3     # rad

association:
  center_gate: 3.0         # m, centre-distance (voxel) gate of stages 1 and 2
  nms_gate: 5.0            # m, centre-distance gate of the scale-NMS
  camera_time_shift: false # official: tracks are projected at the tick's prediction, not at each camera's stamp

fate:
  camera_motion_update: false  # async 2D matches update position and velocity in the image plane (official: off)
  camera_update_verified: false  # ... only from cameras whose pairs back their extrinsic (camera health)
  gamma: 1.0               # gamma in R = gamma C of that update (the official 1e12, "a huge constant", makes it a no-op)
  camera_pixel_std: 1.5    # C: per-bound std = camera_pixel_std + camera_rel_std[class] * box extent, in px
  camera_gate_probability: 0.99  # chi-square gate of the image-plane update (Mahalanobis distance of the bounds)
  camera_match_limit: 0.7  # the update's own 2D matches at async ticks: cost limit on 1 - IoU2D (every class);
                           # the async score matches (theta_async, as tight as IoU >= 0.9) would starve it
  punish_num: 1            # report predicted boxes for at most this many missed sync ticks

baseline:                  # used when switches.fate is false: count-based lifecycle as in Poly-MOT
  max_age: 6               # missed sync ticks before deletion
  min_hit: 1

camera_health:             # online extrinsic correction and exclusion per camera (core/camera_health.py)
  enabled: false
  window: 300              # newest (track projection, 2D box) pairs kept per camera
  min_pairs: 12            # pairs before a rotation correction is fitted
  min_score: 0.4           # pairs only from tracks updated by LiDAR at the tick, with at least this score
  match_iou: 0.3           # IoU of a pair at the coarse offset
  search_px: 450.0         # coarse offset search range per axis (0.1 rad is about 125 px)
  bin_px: 32.0             # coarse offset vote bin
  min_tracks: 4            # distinct tracks among those pairs (pairs of one track share its error)
  noise_px: 2.0            # expected pair noise (px): noise_px + noise_rel * box size (sqrt of w h); residuals
  noise_rel: 0.1           # ... are divided by it (near, large boxes say little about a rotation)
  fit_sigma: 2.0           # a fit is applied when its median normalised residual is at most this ...
  fit_margin: 0.3          # ... and, fitted on half the tracks, beats the stated extrinsic on the others by it
  exclude_sigma: 3.0       # median normalised residual (applied correction, 5 pairs of 2 tracks or more) above
                           # which the camera is left out (its area uncovered)
  min_match_rate: 0.2      # ... or when it matches fewer than this share of the tracks it should see
  rate_ticks: 10           # observations over which that share is taken (once it should have seen 6 tracks)
  interval: 0.4            # s between two observations of a camera (every 2 Hz keyframe; a 20 Hz LiDAR is spread)
  min_correction_deg: 0.15 # smaller fitted corrections are not applied (state ok)
  max_correction_deg: 20.0 # larger ones are not trusted
  fit_excluded: true       # an excluded camera (judged on 5 pairs of 2 tracks) is corrected by any fit
                           # explaining its pairs (median <= fit_sigma), without min_tracks or the held-out test
  border_pairs: false      # boxes cut by the image border also pair, through their uncut edges

classes:
  bicycle:
    motion_model: BICYCLE
    sf_thre_3d: 0.85       # pure-3D score filter (score > thr)
    nms_metric: agiou_bev  # scale-NMS similarity: agiou_bev | iou_bev
    nms_thre: 0.08
    nms_scale: 0.5         # box scale before NMS
    fusion_thre: 0.75      # 3D-2D fusion: cost limit on 1 - IoU2D
    metric: agiou_3d       # stage 1-2 similarity: agiou_3d | agiou_bev
    theta_fm: 1.55         # stage 1 (mix) cost limit on 1 - A-gIoU
    theta_sm: 0.8          # stage 2 (pure 3D)
    theta_tm: 0.5          # stage 3 (pure 2D) cost limit on 1 - IoU2D
    theta_async: 0.7       # async ticks (official high_thre)
    sigma_sync: 0.1        # score decay at sync ticks
    sigma_async: 0.7       # score decay at async ticks
    alpha: 0.6             # s_fused = alpha s3D + (1 - alpha) s2D
    beta: 0.75             # async observation s = beta s2D
    theta_del: 0.05        # delete when the online average score falls below
    max_age: 100           # missed sync ticks
    min_hit: 1
    score_decay: 0.24      # baseline (fate off): score -= score_decay per missed tick
    camera_rel_std: 0.07    # image-plane update: bound std per px of box extent (2D noise + track size error)
    sf_thre_3d_uncovered: 0.15   # pure-3D score filter where no delivering camera covers the box; the three
                                 # *_uncovered keys: LiDAR-only search on 2 seeds (docs/robustness.md)
    sigma_sync_uncovered: 0.8   # score decay at sync ticks of uncovered tracks (none at async ticks)
    theta_del_uncovered: 0.08   # theta_del of uncovered tracks
    score_scale_uncovered: 0.5  # the reported score of a track no tick camera covers, times this (not its
                                 # lifecycle): under sigma_sync_uncovered its score outranks 2D-confirmed ones
  bus:
    motion_model: CTRV
    sf_thre_3d: 0.25
    nms_metric: agiou_bev
    nms_thre: 0.08
    nms_scale: 0.5
    fusion_thre: 0.6
    metric: agiou_bev
    theta_fm: 1.2
    theta_sm: 0.8
    theta_tm: 0.9
    theta_async: 0.6
    sigma_sync: 0.7
    sigma_async: 1.0
    alpha: 0.8
    beta: 0.75
    theta_del: 0.05
    max_age: 100
    min_hit: 1
    score_decay: 0.24
    camera_rel_std: 0.05
    sf_thre_3d_uncovered: 0.0
    sigma_sync_uncovered: 0.8
    theta_del_uncovered: 0.04
    score_scale_uncovered: 1.0
  car:
    motion_model: CTRV
    sf_thre_3d: 0.2
    nms_metric: iou_bev
    nms_thre: 0.08
    nms_scale: 0.8
    fusion_thre: 0.6
    metric: agiou_3d
    theta_fm: 1.1
    theta_sm: 1.5
    theta_tm: 0.1
    theta_async: 0.1
    sigma_sync: 0.45
    sigma_async: 0.8
    alpha: 0.7
    beta: 0.45
    theta_del: 0.07
    max_age: 100
    min_hit: 1
    score_decay: 0.26
    camera_rel_std: 0.045
    sf_thre_3d_uncovered: 0.0
    sigma_sync_uncovered: 0.5
    theta_del_uncovered: 0.04
    score_scale_uncovered: 1.0
  motorcycle:
    motion_model: BICYCLE
    sf_thre_3d: 0.3
    nms_metric: iou_bev
    nms_thre: 0.08
    nms_scale: 1.3
    fusion_thre: 0.65
    metric: agiou_3d
    theta_fm: 1.5
    theta_sm: 1.3
    theta_tm: 0.3
    theta_async: 0.2
    sigma_sync: 0.7
    sigma_async: 1.0
    alpha: 0.55
    beta: 0.55
    theta_del: 0.03
    max_age: 100
    min_hit: 1
    score_decay: 0.28
    camera_rel_std: 0.06
    sf_thre_3d_uncovered: 0.0
    sigma_sync_uncovered: 0.5
    theta_del_uncovered: 0.04
    score_scale_uncovered: 1.0
  pedestrian:
    motion_model: CTRV
    sf_thre_3d: 0.2
    nms_metric: agiou_bev
    nms_thre: 0.08
    nms_scale: 1.1
    fusion_thre: 0.1
    metric: agiou_3d
    theta_fm: 0.9
    theta_sm: 1.8
    theta_tm: 0.3
    theta_async: 0.8
    sigma_sync: 0.75
    sigma_async: 0.7
    alpha: 0.75
    beta: 0.65
    theta_del: 0.15
    max_age: 100
    min_hit: 1
    score_decay: 0.18
    camera_rel_std: 0.07
    sf_thre_3d_uncovered: 0.05
    sigma_sync_uncovered: 0.8
    theta_del_uncovered: 0.04
    score_scale_uncovered: 1.0
  trailer:
    motion_model: CV
    sf_thre_3d: 0.0
    nms_metric: iou_bev
    nms_thre: 0.08
    nms_scale: 0.7
    fusion_thre: 0.2
    metric: agiou_3d
    theta_fm: 0.8
    theta_sm: 0.8
    theta_tm: 0.1
    theta_async: 0.2
    sigma_sync: 0.65
    sigma_async: 1.0
    alpha: 0.65
    beta: 0.05
    theta_del: 0.01
    max_age: 100
    min_hit: 1
    score_decay: 0.22
    camera_rel_std: 0.06
    sf_thre_3d_uncovered: 0.0
    sigma_sync_uncovered: 0.8
    theta_del_uncovered: 0.08
    score_scale_uncovered: 1.0
  truck:
    motion_model: CTRV
    sf_thre_3d: 0.3
    nms_metric: agiou_bev
    nms_thre: 0.08
    nms_scale: 0.5
    fusion_thre: 0.7
    metric: agiou_3d
    theta_fm: 1.25
    theta_sm: 1.2
    theta_tm: 0.2
    theta_async: 0.1
    sigma_sync: 0.2
    sigma_async: 0.8
    alpha: 0.65
    beta: 0.65
    theta_del: 0.05
    max_age: 100
    min_hit: 1
    score_decay: 0.28
    camera_rel_std: 0.05
    sf_thre_3d_uncovered: 0.15
    sigma_sync_uncovered: 0.1
    theta_del_uncovered: 0.04
    score_scale_uncovered: 1.0
