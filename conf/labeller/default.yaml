# Morse labelling (morphnet.morse.describe) with every strategy listed; unknown keys are rejected.
strategies: [initial, distal, max]   # any of initial, distal, max, sampled
tol: 1.0e-6                           # margin (rad) below which a label is flagged ambiguous
n_directions: 1000                    # directions of the "sampled" strategy
tau: default                          # robust max tolerance: default | certifiable (needs store.certify) | a number
