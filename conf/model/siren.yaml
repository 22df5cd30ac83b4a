# SIREN value network: V(x, tau) = l(x) + (tau / T) * output_scale * NN(encode(x), encode(tau)).
width: 64
depth: 3                     # hidden sine layers
omega_0: 30.0
first_omega_0: 30.0
output_scale: 1.0
