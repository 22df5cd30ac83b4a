# SIREN value network: V(x, tau) = l(x) + (tau / T) * output_scale * NN(encode(x), encode(tau)).
# width, depth (hidden sine layers), omega_0, first_omega_0, output_scale: the defaults of
# neural_ras.neural.options.ModelOptions (a 3 x 64 network at omega_0 = 30).
defaults:
  - base_model
  - _self_
