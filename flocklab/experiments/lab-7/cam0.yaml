%YAML:1.0
---
# flocklab camera calibration (OpenCV FileStorage YAML)
camera_name: "cam0"
calibration_date: "2026-12-15T14:22:57+00:00"
image_width: 1024
image_height: 768
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1534.0, 0.0, 515.2,
           0.0, 1534.0, 380.6,
           0.0, 0.0, 1.0 ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.12, 0.03, 0.0004, -0.0003, 0.0 ]
# pose, world -> camera: X_cam = Rodrigues(rvec) X_world + tvec (radians, metres)
rvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 2.221441469079183, -2.221441469079183, 0.0 ]
tvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.0, -0.35000000000000003, 2.0 ]
notes: "PLACEHOLDER: the nominal pose of the synthetic rig (2 m above a 1.6 m x 1.0 m table), not a calibration. Replace this file with the output of flocklab calibrate intrinsics/extrinsics for your camera (docs/calibration-files.md)."
