# Collision detector and tension-bound manager (cdpr_collision, docs/design.md §7 and §8). SI units.
# Every field may be overridden per node with `--ros-args -p <field>:=<value>`; an invalid value
# stops the node with exit code 2 and a message naming the field.
detector:
  # Length residual r_i = l_meas,i - ||A_i - B_i(p, theta)|| (cable contact, kind CABLE)
  length_onset_threshold: 0.00035    # m, on the window mean; 6 sigma of that mean for 0.1 mm noise
  length_release_threshold: 0.0002   # m; hysteresis (must be below the onset threshold)
  onset_samples: 3                   # window N: onset when the mean of the last N residuals > threshold
  end_samples: 3                     # consecutive samples below release to end a contact
  noise_factor: 6.0                  # adaptive: onset >= noise_factor * noise std / sqrt(N) (~1e-9 false/step)
  noise_time_constant: 1.0           # s, residual noise estimator
  warmup_samples: 20                 # no cable onset in the first 20 samples (0.2 s, noise estimate converging)
  # Wrench residual w_res = I_s a + C - W tau - w_g (platform contact / payload change)
  wrench_filter_time_constant: 0.03  # s, first-order low-pass of w_res
  force_onset_threshold: 5.0         # N
  force_release_threshold: 2.5       # N
  torque_onset_threshold: 1.0        # N m
  torque_release_threshold: 0.5      # N m
  wrench_onset_samples: 5            # samples above a threshold to confirm PLATFORM
  wrench_end_samples: 10             # samples below both release thresholds to end it
  payload_samples: 50                # samples (0.5 s) of persistent pure vertical force -> PAYLOAD
  payload_horizontal_ratio: 0.25     # pure vertical: |f_xy| <= ratio * |f_z|
  payload_adapt_mass: true           # adopt the new mass after a payload change (event then ends)
  tension_sample_lag: 0              # 0: tensions@t_k were applied over [t_(k-1), t_k] (cdpr_sim)
  max_step_gap: 0.05                 # s; a larger stamp gap restarts the twist finite difference
manager:
  ramp_time: 1.0                     # s, reduction 0 -> 1 and restoring ramp (quintic smoothstep)
  hold_time: 1.0                     # s, wait after the detected end of contact before restoring
  feasibility_margin: 2.0            # N, a limited release stops at the lowest feasible bound + margin
  feasibility_check: true            # static-hold feasibility supervisor on
  include_external_wrench: false     # hold wrench -(w_g) only; true: -(w_g + detector wrench residual)
  management: true                   # false: nominal bounds at every step (unmanaged baseline)
