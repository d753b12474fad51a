# morphnet-simulate: the motion of a robot under actuation over time (implicit PRB dynamics, docs/physics.md
# §8), with its Morse classes along the way. Writes motion.h5 (or .npz) and figures into the run directory.
#   morphnet-simulate                                         # tip magnet, field turning at 1 Hz
#   morphnet-simulate profile.frequency=4 time.duration=1
#   morphnet-simulate profile.kind=step 'profile.after=[0.02, -0.02]'
#   morphnet-simulate profile.kind=path path=ramp path.angle=150 profile.time=0.5
#   morphnet-simulate scene=mag3_planar damping.fluid=water
defaults:
  - scene: tip_magnet_planar
  - path: rotate             # the tracing path of profile.kind=path (rotate | ramp | line | file)
  - _self_

profile:                     # morphnet.dynamics.actuation.ProfileConfig
  kind: rotate               # rotate | step | path
  time: 1.0                  # path: seconds to run through the path (then held)
  frequency: 1.0             # rotate: Hz (negative: the other way)
  magnitude: null            # rotate: |B| (T); null = the scene's field bound
  phase: 0.0                 # rotate: field angle at t = 0 (deg from +z toward +x)
  at: 0.0                    # step: time of the jump (s)
  before: null               # step: actuation before (list, SI); null = zeros
  after: null                # step: actuation after (list, SI)
time:
  dt: 2.0e-3                 # s; implicit midpoint: chosen for accuracy (no stability limit)
  duration: 2.0              # s, a whole number of steps
  save_every: 5              # keep every this many steps
  tol: 1.0e-9                # Newton tolerance (rad)
  max_iter: 16               # Newton iterations before a step is halved
  adaptive: false            # error-controlled steps per sample (dt: the first one; kept times every save_every·dt)
  rtol: 1.0e-3               # adaptive: relative tolerance of a step's local error in the joint angles
  atol: 1.0e-6               # adaptive: absolute tolerance (rad)
  h_min: 1.0e-9              # adaptive: smallest step (s); a step that would go below it fails the sample
  h_max: null                # adaptive: largest step (s); null = the kept times' spacing
damping:
  retardation: 0.01          # Kelvin–Voigt τ = η/E (s): mode n has damping ratio τ ω_n / 2
  fluid: none                # none | water | blood (viscous drag per length, slender-body theory)
inertia:                     # filled in where the scene gives none
  density: 1100.0            # rod (kg/m³)
  magnet_density: 7500.0     # magnets given by diameter and height (kg/m³, sintered NdFeB)
steps:                       # step-dataset mode (n > 0): random actuation steps → class after the motion
  n: 0                       # number of steps (0: off; the single motion of `profile` instead)
  seed: 0
  before: null               # the start actuation (list, SI); null = zeros (the robot at rest there)
  random_before: false       # true: every step starts from its own random actuation (before must be null)
  band: 0.02                 # settling band (fraction of the length)
  hold: 0.25                 # s in the band before the end of the run, else the motion counts as unsettled
                             # (converged = false: left out of training); about a first period or more
  out: steps                 # file stem (steps.h5, a morphnet dataset with inputs actuation_before, actuation:
                             # morphnet-train data.path=…/steps.h5): labels/<s>, quasi_static/<s>, static/<s>,
                             # start/<s>, transient/<s>, settling_time, motion_status, converged (settled)
strategies: [initial]        # Morse strategies labelled at every kept time; the first one is plotted
out: motion                  # file stem in the run directory
format: h5                   # h5 | npz
plot: true                   # motion_frames.png, motion.gif, motion_counts.png, motion_energy.png, motion_tip.png
gif: true
overwrite: false             # replace an earlier run's motion file and figures in the run directory
frames: 8                    # panels of the frame strip
progress: true
dtype: float64
device: cpu
threads: 1

hydra:
  callbacks:  # an earlier run's .hydra/ records in a reused run dir move to .hydra/previous/<time>/
    keep_records: {_target_: morphnet.util.hydra.KeepRunRecords}
  run:
    dir: outputs/simulate/${scene.name}/${now:%Y-%m-%d_%H-%M-%S}-${morphnet.run_id:}
  job:
    chdir: false
