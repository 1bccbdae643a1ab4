# Bridge -> backend: one endoscope camera image.

Envelope header             # stamp_ns = capture (exposure middle) time
string encoding           # "jpeg", "png" (8-bit BGR/gray as encoded) or "bgr8" (raw rows, 3 bytes per pixel)
uint32 width_px
uint32 height_px
float64 fx_px             # calibrated pinhole intrinsics of this image
float64 fy_px
float64 cx_px
float64 cy_px
float64[5] distortion     # OpenCV k1 k2 p1 p2 k3 (zeros: undistorted)
uint8[] data
