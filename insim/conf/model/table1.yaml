# The paper's Table 1 as data: each model is a list of [quantity, process] blocks; 9
# navigation and 3 lever-arm states are always added (18, 24, 27 states).
# Quantities: gyro_bias, accel_bias, gyro_scale, accel_scale.
# Processes: constant, random_walk, gauss_markov. Add your own, e.g.
#   insim '+model.m18=[[gyro_bias,random_walk],[accel_bias,random_walk],[accel_bias,gauss_markov]]' 'models=[m6,m18]'
m6:
  - [gyro_bias, random_walk]
  - [accel_bias, random_walk]
m12:
  - [gyro_bias, random_walk]
  - [accel_bias, random_walk]
  - [gyro_scale, constant]
  - [accel_scale, constant]
m15:
  - [gyro_bias, random_walk]
  - [accel_bias, random_walk]
  - [gyro_scale, constant]
  - [accel_scale, constant]
  - [gyro_bias, gauss_markov]
