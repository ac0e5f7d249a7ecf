# Expert returns used by `dreamer-peac report` to normalise fine-tuning returns:
#
#     normalised score = return / expert_return(suite, task)
#
# Give your own file with `dreamer-peac report RUNS_DIR --experts PATH` (same format).
#
# Format
#   experts:
#     <suite>:                     # a suite name as in envs.registry (walker_mass, quadruped_mass, ...)
#       <task>: 984.0              # a bare number, or a mapping:
#       <task>: {return: 984.0, source: <key of `sources` or free text>, status: verified|unverified|placeholder}
#       "*": {...}                 # optional: used for every task of the suite without its own entry
#   A `return` of null (status placeholder) means "no expert return known": runs of that task are reported
#   raw (per-task tables, raw aggregates per suite) with a warning. They are never dropped.
#   status `unverified` values are used, but the report prints one warning listing them.
#
# Where the defaults come from -- READ THIS before quoting normalised numbers
#   * The PEAC paper (NeurIPS 2024, Sec. 5) trains DDPG experts for 2M steps per downstream task and
#     normalises by their return, but it does not print those returns, and the official code
#     (thu-ml/CEURL) ships no expert or rliable code. So the paper's own experts are NOT available.
#   * The DMC numbers below are the standard URLB "expert" returns (DDPG trained from scratch for 2M
#     frames on the standard, unmodified walker / quadruped, states) as later tabulated in the CIC paper
#     (Laskin et al. 2022, "CIC: Contrastive Intrinsic Control for Unsupervised Skill Discovery",
#     arXiv:2202.00161, expert-score table). They are written here FROM MEMORY and could not be checked
#     against the paper while writing this file, hence `status: unverified`. Check them against that
#     table before publishing; if one is wrong, fix it here.
#   * Sanity check against the PEAC paper: normalising the paper's image-based DMC detailed table
#     (Table "Detailed results in image-based DMC") with these values gives PEAC-LBS 0.85 and DIAYN 0.53,
#     where the paper prints 0.92 and 0.56. So the paper's own (cross-embodiment, 2M-step DDPG) experts are
#     roughly 7% lower than these. Normalised numbers from this file are self-consistent between methods
#     but are not directly comparable with the paper's printed normalised averages.
#   * The same expert is used for every embodiment (mass / damping scale) of a suite, as the paper
#     normalises per task, not per embodiment.
#   * Robosuite: no published expert figure for these arms / tasks; placeholders (reported raw).

sources:
  urlb_cic: >-
    URLB DDPG-from-scratch 2M-frame expert returns (Laskin et al. 2021, URLB), as tabulated in
    Laskin et al. 2022 (CIC, arXiv:2202.00161). Quoted from memory, not re-checked: unverified.
  none: placeholder, no published figure

experts:
  walker_mass: &walker
    stand: {return: 984.0, source: urlb_cic, status: unverified}
    walk:  {return: 971.0, source: urlb_cic, status: unverified}
    run:   {return: 796.0, source: urlb_cic, status: unverified}
    flip:  {return: 799.0, source: urlb_cic, status: unverified}
  quadruped_mass: &quadruped
    stand: {return: 920.0, source: urlb_cic, status: unverified}
    walk:  {return: 866.0, source: urlb_cic, status: unverified}
    run:   {return: 888.0, source: urlb_cic, status: unverified}
    jump:  {return: 888.0, source: urlb_cic, status: unverified}
  quadruped_damping: *quadruped
  # Morphology and mixed suites (issue 12). walker_length reuses the standard walker's experts: a
  # different foot changes what is reachable, so these are unverified twice over. No published expert
  # exists for the cheetah (URLB has none), the humanoid, or the pairs (whose return mixes two robots):
  # placeholders, reported raw.
  walker_length: *walker
  cheetah_torso_length:
    "*": {return: null, source: none, status: placeholder}
  walker_cheetah:
    "*": {return: null, source: none, status: placeholder}
  walker_humanoid:
    "*": {return: null, source: none, status: placeholder}
  robosuite_door:
    "*": {return: null, source: none, status: placeholder}
  robosuite_lift:
    "*": {return: null, source: none, status: placeholder}
  robosuite_peg_in_hole:
    "*": {return: null, source: none, status: placeholder}
