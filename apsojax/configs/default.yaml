# apsojax configuration: every key at its default (apsojax.config.load_config reads this to the defaults).
#
# Every section and key is optional: copy only what you change, e.g.
#     tracker: {method: hpso}
#     fitness: {silhouette: paper}
# Use it with `apsojax track SEQ --config my.yaml` (also demo, thresholds, compare).
# "Paper" below is Ivekovic, John & Trucco (2010), "Markerless multi-view articulated pose estimation using
# adaptive hierarchical PSO"; values marked "ours" are choices the paper leaves open.
# Relative paths are relative to the folder of the file they are written in. A key given twice is an error.

tracker:                      # static choices: changing one recompiles the frame program
  method: apso                # apso (adaptive, §6) | hpso (12-step hierarchy at A = 2, §5) | pso (flat 31-D search) | apf (annealed particle filter baseline)
  n_particles: 10             # swarm size of every hierarchical step (paper §7: 10)
  flat_particles: 133         # swarm size of the flat pso baseline (ours: 133 gives 8454, HPSO's 8426 evaluations per frame to 0.3%)
  scoring: placed             # segments a step scores: placed (those placed so far; ours) | whole (every segment, the paper's)
  predict: none               # swarm centre: none (last estimate; the paper's) | velocity | damped (x hpso.damping) | ar (AR(1) fitted online, §8)
  anchor: centroid            # root position: centroid (moves with the triangulated silhouette centroid; ours) | torso (the centroid of the silhouette in the last estimate's trunk band) | none (with predict)
  recover: true               # lost-track test (whole-body fitness vs its running statistics) and one recovery pass (ours)
  keypoint_pose: true         # frames with 2D keypoints: start from the pose they triangulate to where it fits better, and try it in the recovery (ours; apsojax/keypose.py)
  trunk_refine: hips          # after each pass: the trunk's 8 DOFs searched once more, limbs held in the world: hips (scored as the trunk steps and the thighs; ours) | placed (as the trunk steps, sessions 8-13) | whole | none (Table 2 alone)
  trunk_torso: held           # the trunk search's torso: held (the pelvis turns under a torso kept in the world, plus the torso's own move; ours; with hips: the suite -0.7 mm, walks/jog/run 0.4-3 mm better, RESULTS §23.1) | free (its DOFs searched as they are, sessions 8-13)
  body_refine: true           # after each pass: all 31 DOFs searched once more together on the whole body (ours; hierarchies of 2+ steps; the suite: -3 mm, 13 of 14 better, RESULTS §21)
  limb_hypotheses: true       # body_refine: each limb's best configuration from a fixed library (apsojax/limbs.py, 85 evaluations a pass) starts a particle where it beats the estimate (ours; the kicks and punches, RESULTS §22)
  body_particles: 20          # body_refine: its swarm size (box: the A = 2 box x hpso.trunk_inertia / 2; 20 x 33 moves: ~680 evaluations a pass)
  max_iterations: 200         # static cap on PSO moves per search (ours; the schedule itself stops at 60 for A = 2)
  partial: true               # evaluate per particle only the segments a step moves (same values, ~2.5x faster; 2d sampler)
  apf_layers: 10              # apf: annealing layers per frame (ours: 10 x 843 particles = 8430, HPSO's 8426 evaluations per frame)
  apf_particles: 843          # apf: whole-body particles per layer (10 x 843: HPSO's evaluations per frame)
  apf_noise: particles        # apf: diffusion after layer 0: particles (survival x the layer's weighted particle covariance, D&R's adaptive diffusion) | schedule (std spread x half-range x survival^(layer/2), fixed)
  apf_estimate: mean          # apf: the frame's estimate: mean (weighted mean of the last layer, Balan et al. 2005) | best (its fittest particle)

fitness:                      # the edge + silhouette fitness (§4.3); static sizes (changing one recompiles)
  silhouette: symmetric       # symmetric (ours: also penalises image silhouette the model leaves uncovered) | paper (§4.3, one-directional)
  sampler: 2d                 # 2d (samples each cone's projected region and outline) | 3d (points on the cone surfaces, the paper's wording)
  surface_points: 1000        # silhouette samples per view (>= 18, one per cone)
  edge_points: 1000           # outline samples per view, both sides together
  coverage_points: 128        # sampled image-silhouette pixels per view (symmetric term only)
  keypoint_weight: 0.5        # weight of the 2D-keypoint term (ours; only where the sequence has keypoints: `track --keypoints`
                              # or those the import used; without keypoints the term is 0): fitness = edge + silhouette + w * keypoint
  keypoint_sigma_px: 10.0     # scale of the term's Geman-McClure distance, pixels per 1000 pixels of the image's longer side (ours)

pso:                          # swarm coefficients (§3, eq. 1 and 2); arrays: changing them does not recompile
  c1: 2.0                     # cognitive acceleration (paper: c1 = c2 = 2)
  c2: 2.0                     # social acceleration
  delta_alpha: 0.04992887122589985  # inertia schedule step Δα = ln(10 A)/C with A = 2 and C = 60 changes: ln(20)/60
  inertia_stop: 0.1           # a search ends once the inertia w = A exp(-k Δα) falls to this (paper: 0.1)
  vmax_fraction: .inf         # velocity clamp as a fraction of each DOF's range; .inf (or null) = none, as in the paper

apso:                         # the adaptive scheme (§6)
  w0: 0.5                     # starting inertia after a good estimate, quality >= tau1 (paper §7: 0.5)
  w1: 1.2                     # after an average one, tau0 <= quality < tau1 (paper: 1.2)
  w2: 2.0                     # after a bad one, quality < tau0 (paper: 2.0); w0 < w1 < w2
  rule: online                # tau0/tau1: online (running statistics of the run's own qualities; ours) | fixed (§6.2, below)
                              # online needs no ground truth: tau1 = mean - online_k1 * d, tau0 = mean - online_k0 * d
  thresholds: null            # rule fixed (naming a file selects it): a thresholds YAML (`apsojax thresholds SEQ --out FILE`, §6.2) or null: the
                              # bundled ones derived from the example walk for this fitness.silhouette and tracker.scoring
  online_rate: 0.2            # rule online: weight of a new frame in the running mean / mean absolute deviation d
  online_k1: 4.0              # tau1 = running mean - online_k1 * d
  online_k0: 6.0              # tau0 = running mean - online_k0 * d (online_k1 <= online_k0)
  online_floor: 0.002         # least d (quality units); also the lost-track test's
  online_prior: 0.01          # d after the first frame
  online_clip: 3.0            # a new value enters the statistics clipped to mean +- online_clip * d (robust update)
  escape_scale: 0.0           # > 1: a step still below tau1 after its w2 search is searched once more with its A = 2 box x escape_scale (ours; 0: off)

hpso:                         # HPSO (§5) and the flat pso baseline
  inertia: 2.0                # starting inertia A (paper: 2, i.e. 60 moves per step, the swarm visits the whole range)
  range_scale: 1.0            # multiplies every step's search half-range (ours; 1 = the ranges in apsojax.hierarchy)
  bound_factor: 2.0           # search bounds = joint limits ∩ centre ± bound_factor × the initial box (ours; .inf:
                              # the joint limits alone, the paper's; 2 stops 1 in 20 HPSO runs flipping an arm)
  damping: 0.5                # tracker.predict damped: centre = last estimate + damping * last velocity (every method)
  motion_rate: 0.3            # weight of a new frame in the AR fit and in the per-DOF prediction-error average
  box_growth: 2.0             # a DOF's search box is at least box_growth * its recent prediction error (0: off; ours)
  box_cap: 2.0                # ... and at most box_cap * its A = 2 box
  lost_k: 5.0                 # lost: whole-body fitness > running mean + lost_k * d (.inf: never; tracker.recover)
  lost_floor: 0.02            # ... with d at least lost_floor * the running mean fitness (healthy frames drift a few %)
  lost_warmup: 3              # ... tested only once this many frames have set the running statistics
  recover_scale: 2.0          # the recovery pass searches every step at A = 2 with boxes x recover_scale
  velocity_gain: 1.0          # particle 4 of every step at last + velocity_gain * last velocity, bounds widened to it (0: off; ours)
  anchor_gain: 1.0            # tracker.anchor centroid|torso: the swarm centre's root moves by anchor_gain x the centroid's shift
  trunk_inertia: 0.5          # tracker.trunk_refine: the trunk search's starting inertia A (box: A/2 x the A = 2 box; 0.5: 33 moves; ours)
  anchor_radius: 200.0        # tracker.anchor torso: half-width (mm) of the trunk band whose silhouette samples set the centroid
  motion_prior: 0.01          # lambda: the first pass's searches minimise fitness + lambda * sum_d rho((x_d - centre_d) / h_d), h_d the DOF's A = 2 half-range (0: off, the paper's; ours: the suite -3.9 mm, RESULTS §24.1)
  motion_prior_scale: 1.0     # c of rho(u) = u^2 / (1 + u^2 / c^2) (Geman-McClure): a DOF costs at most lambda * c^2; .inf: quadratic

apf:                          # the annealed particle filter baseline (Deutscher & Reid 2000; Balan et al. 2005); arrays
  survival: 0.5               # target particle survival rate alpha per layer (sets each layer's beta); the noise variance shrinks by it per layer
  spread: 0.1                 # layer-0 noise std as a fraction of each DOF's search half-range (ours, measured on the example walk; times hpso.range_scale)

observe:                      # image cues (host side, OpenCV): see apsojax.observe.ObserveConfig; grey levels 0..255, sizes in px
  correct_exposure: true      # fit and undo a global frame ≈ gain * plate + offset change before differencing
  exposure_stride: 6          # the exposure fit uses every n-th pixel in x and y
  exposure_iterations: 4      # rounds of trimmed least squares in that fit
  max_gain: 2.0               # gains outside [1/max_gain, max_gain] count as a failed fit (offset only); >= 1
  diff_threshold: 18.0        # minimum |frame - corrected plate| of a foreground pixel
  diff_sigmas: 6.0            # ... and at least this many times the noise level the exposure fit measured
  contrast_fraction: 0.4      # a foreground pixel also differs from the plate by this fraction of the local maximum difference (0: off)
  contrast_radius: 2          # radius of that local maximum
  shadow_lo: 0.3              # range of a cast shadow's darkening factor (frame / plate); 0 < shadow_lo <= shadow_hi <= 1
  shadow_hi: 0.95
  shadow_window: 5            # side of the window in which a shadow must be the plate times one factor
  shadow_residual_sigmas: 3.0 # the window's RMS residual must stay below max(shadow_residual_min, this * noise)
  shadow_residual_min: 3.0
  shadow_min_plate: 8.0       # no shadow test on plate pixels darker than this
  shadow_min_texture: 0.0     # the plate's std in the window must be >= this many noise levels to vouch for a shadow (0: off)
  open_size: 3                # square opening kernel against speckle and shadow rims (<= 1: none)
  close_size: 1               # square closing kernel (<= 1: none)
  max_hole_area: 40           # background holes smaller than this are filled
  min_component_area: 100     # foreground components smaller than this are dropped
  max_component_gap: 0        # > 0: components further than this (px) from the largest one are dropped too
  edge_threshold: 40.0        # Sobel gradient magnitudes below this are dropped
  edge_dilation: 5            # edges are kept only within this distance of the silhouette
  edge_band: 0                # > 0: edges kept only within this distance of the silhouette's boundary, not inside it
  edge_percentile: 100.0      # the edge map is divided by this percentile of its nonzero values (100: its maximum)
  edge_blur: 1.5              # Gaussian sigma smoothing the edge map
  silhouette_blur: 1.0        # Gaussian sigma of the silhouette map (0: the binary mask)
  silhouette_fill: 0          # closing (px) of the mask for the silhouette map only, against holes (<= 1: none)
  max_foreground_fraction: 0.5 # a view whose silhouette is empty, or covers more than this fraction of its image, is refused
  missing_views: error        # error | skip: a view lost at a frame (its image or mask missing or unreadable, or its
                              # silhouette refused) stops the run, or is skipped for that frame (tracked on the other
                              # views, at least 2; a warning names the file; records/views.npy and summary.json say which)

initialise:                   # the self-initialisation (`track` without ground truth or --init-pose; apsojax.initialise)
  window: 10                  # after the first frame, the body's lengths fitted by tracking this many frames with each candidate body (ours; apsojax/bodyfit.py; 0: off, 2-3 minutes faster on 2 cores; `track --frames A:B` caps it at the B-A-1 frames tracked)
  window_trials: 2            # trials of each window run (their mean fitness scores a body)
  window_search: parabolic    # parabolic (every length factor +-step from one body, moved to its parabola's vertex, all at once) | coordinate (one factor at a time)
  seed: 0                     # the searches' random key

body: null                    # a BodyDims YAML (lengths:, radii:) or null: estimated from the ground truth of the
                              # initial frame (a sequence without ground truth needs one)
