# Aerial photogrammetry flight (paper Fig. 1): parallel strips joined by coordinated banked
# turns, over WGS84 near Wuhan (the paper's group). Strips are flown back and forth, then the
# same lines in reverse order, until duration_s.
# Keys and defaults (insim.simulation.survey.SurveyParams, their one definition; set any):
#   duration_s: 3600        lat_deg: 30.5           lon_deg: 114.3
#   height_m: 1000          # flying height above the ellipsoid, within [-1000, 30000] m
#   speed_mps: 70           strip_length_m: 6000    strip_spacing_m: 400
#   n_strips: 6             strip_heading_deg: 0
#   bank_deg: 25            # coordinated-turn bank
#   roll_time_s: 4          # roll-in / roll-out duration
#   lead_in_s: 60           # straight flight before the first strip
#   climb_m: 0              # optional climb during the lead-in, at climb_rate_mps: 3
#   pitch_trim_deg: 2
# Every value must be finite and physical (the ranges are SurveyParams' field metadata; a bad
# value is an error naming the key). (kind: survey_strips is the default too.)
