# Synthetic-world preset "rough-site": a work site hard enough to tune on (issue 14). Rough
# ground moves the cameras in 6-DoF, the rig vibrates (motion blur), SLAM is handed a slightly
# wrong calibration, clouds and shade change the light faster than the auto-exposure follows,
# the sun glares and haze lowers far contrast. Any key may be overridden in the URI.
name: rough-site
description: Mostly soil and gravel; 3 cm RMS ground roughness (0.5-5 m), stones, ruts; rig vibration; Kalibr-sized calibration errors; cloud shadows, sun/shade, lagging auto-exposure, glare, haze.
soil: 0.55
gravel: 0.35
asphalt: 0.10
terrain: 0.03             # RMS height of the wave part (m), wavelengths below
terrain_wl_min: 0.5       # m
terrain_wl_max: 5.0       # m
stones: 0.05              # stones per m^2
stone_height: 0.05        # m
ruts: 0.04                # rut depth (m), two ruts 1.8 m apart along x
vibration: 0.08           # rig roll/pitch vibration amplitude (deg) at 11-26 Hz
vibration_m: 0.002        # heave vibration (m)
shutter: 0.01             # exposure time for the vibration blur (s)
calib_baseline_scale: 1.003   # baseline given to SLAM / true
calib_rot_deg: 0.05           # residual left-right yaw of the true right camera (deg)
calib_fx_scale: 1.002         # focal length given / true
calib_cx_px: 0.5              # principal point given - true (px)
clouds: 0.5               # light lost in cloud shadow
shade: 0.45               # light lost in sun/shade patches
ae_tau: 0.6               # auto-exposure time constant (s)
glare: 0.35               # veil strength near the sun
haze: 0.004               # extinction (1/m), ~750 m visibility
