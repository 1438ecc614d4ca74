# A reference trajectory, 10 Hz or faster: the reference table of the logs (insim/formats/logs.py),
# KF-GINS text (whitespace separated, no header) or, for a .csv name, CSV with these column names:
#   week, time_s, lat_deg, lon_deg, height_m, vel_n_mps, vel_e_mps, vel_d_mps, roll_deg, pitch_deg, heading_deg
# It is the format of data.reference and of the reference.txt/.csv that experiment=export writes:
#   insim trajectory=file trajectory.path=/data/flight.txt
#   insim trajectory=file trajectory.path=outputs/export/<time>/reference.csv
# The survey-flight keys are unused (the file's span is the flight).
kind: file
path: ???
