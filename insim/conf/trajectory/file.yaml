# A reference trajectory from CSV (header: time_s,lat_deg,lon_deg,height_m,vel_n_mps,
# vel_e_mps,vel_d_mps,roll_deg,pitch_deg,heading_deg; 10 Hz or faster):
#   insim trajectory=file trajectory.path=/data/flight.csv
kind: file
path: ???
duration_s: 3600        # unused for files (the file's span is used)
