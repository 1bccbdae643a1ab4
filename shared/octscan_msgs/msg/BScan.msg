# Bridge -> backend: one radial OCT B-scan (one probe rotation) in polar form.
# Image rows are depth, columns are A-lines. Row r lies at radius start_radius_mm + r * depth_pixel_mm
# from the probe axis; A-line k at angle 2 pi k / a_lines about the probe direction n from the x axis
# of the probe frame (shared/PROTOCOL.md, "Frames").

Envelope header             # stamp_ns = end of the rotation
string encoding           # "mono8" (raw rows, 1 byte per pixel) or "png" (8-bit gray)
uint32 a_lines            # columns
uint32 depth_samples      # rows
float64 start_radius_mm   # radius of row 0 from the probe axis (the sheath's inner wall)
float64 depth_pixel_mm    # radial size of one row
uint8[] data
