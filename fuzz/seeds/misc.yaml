radar_offset: -0.31
radar_doppler_beta: 0.05024
