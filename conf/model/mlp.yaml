# MLP surrogate: raw actuation u → features (standardised u; for field scenes also |B| and the field
# direction, computed inside the model) → hidden layers → one softmax head per strategy (+ regression).
hidden: 128
depth: 3
activation: silu          # relu | silu | gelu | tanh | elu | leaky_relu | mish
dropout: 0.0
residual: false
layer_norm: false
features: auto            # auto | [raw] | [raw, field] | [field]
harmonics: 0              # planar field: add cos kφ, sin kφ of the field angle for k = 2…harmonics
num_classes: null         # {strategy: C}; null = max class in the data + 1
regression: null          # null | projections_initial (v·t_k per link) | projections_<strategy> | theta
                          # | settling_time (a step dataset: seconds until the motion stays in its band)
optim:
  lr: 3.0e-3
  weight_decay: 1.0e-4
  scheduler: cosine       # cosine (linear warmup) | onecycle | none
  warmup_fraction: 0.03
  min_lr_ratio: 0.01
  label_smoothing: 0.0
  regression_weight: 1.0
