name: Synthetic work site (built in)
uri: "synthetic:NAME?key=value&..."
format: >-
  Generated on the fly by vslam.io.synthetic: a procedural outdoor work site (soil, gravel and
  asphalt ground textured at 0.8 cm to 51 cm texels, rocks, crates, containers, poles, bushes and
  trees 2-40 m from the path, buildings farther out, a tree line at 180 m, sky) rendered as
  rectified stereo pairs by warping textured planes on the CPU. Deterministic per seed.
names:
  lemniscate: figure-eight 19 m long x 10 m wide (the paper's path), 2 laps at 0.3 m/s, 20 Hz
  square-loop: 10 m square with rounded corners, 1 lap
  straight: 30 m straight line
keys:
  common: >-
    duration, speed, rate, seed, width, height, hfov, noise (gray levels), exposure (gain drift),
    blur (shutter fraction), preset (default | sparse | repetitive | FILE.yaml), density,
    contrast, repetition, min_distance, max_distance (object distance band from the path, m),
    ins_tau (INS error correlation time, s), ins_rate (Hz, default 20)
  rough_site: >-
    terrain (height RMS, m), terrain_wl_min, terrain_wl_max, stones, stone_height, ruts,
    vibration (deg), vibration_m, shutter, calib_baseline_scale, calib_rot_deg, calib_fx_scale,
    calib_cx_px, clouds, cloud_scale, wind, shade, ae_tau, glare, sun_az, sun_el, haze
    (all off by default; preset=rough-site sets them)
  lemniscate: laps
  square-loop: laps, side
  straight: distance
cameras: >-
  Rectified stereo, default 752x480, fx = fy = 376 (HFOV 90 deg), principal point at the image
  centre, baseline 0.32 m, mounted 2.0 m above ground, 1.2 m ahead of the base, pitched 5 deg down.
calibration_source: exact (the camera is defined, not estimated)
ground_truth: >-
  Exact left-camera poses; `ins` channel emulates the paper's GNSS/INS (20 Hz, 1 sigma 0.05 m per
  horizontal axis, 0.03 m vertical, 0.10 deg roll/pitch, 0.09 deg heading).
how_to_obtain: nothing to download; write files with `vslam synth NAME --out DIR [--format euroc|rosbag1|rosbag2]`
presets: datasets/presets/*.yaml (default, sparse, repetitive, rough-site)
example: "vslam info 'synthetic:lemniscate?laps=0.5&seed=3'"
