# Digital twin only -> backend: the true state, for metrics and tests. A real robot has none of
# this; the controller must never use it.

Envelope header
float64[5] q_true                  # true [alpha_rad, beta_rad, d_mm, camera_x_mm, camera_y_mm]
float64[3] probe_position_c0_mm    # true lens position t_c0_oct
float64[9] probe_rotation_c0       # true R_c0_oct, row-major; its third column is n
float64[3] camera_position_c0_mm   # true t_c0_ck
float64[3] tissue_normal_c0        # m, unit, out of the tissue
float64[3] tissue_point_c0_mm      # a point of the undeformed tissue plane
float64 gap_mm                     # sheath-to-tissue distance in the imaging plane (negative: pressed in)
float64 penetration_mm             # how far the compliant tissue is pressed in (>= 0)
uint8 contact_state                # 1 no object, 2 near, 3 contact (Section VI-B)
float64[4] marker_uv_px            # true image positions of markers 0 and 1 [u0, v0, u1, v1] in the latest frame
float64[2] marker_visible_fraction # of markers 0 and 1 in the latest frame
uint64 frame_seq                   # header.seq of the latest EndoscopeFrame
uint64 bscan_seq                   # header.seq of the latest BScan
