# Units of one anatomical muscle (e.g. the three deltoid heads) form a group; sides never mix.
name: anatomical
params:
  k: null      # target number of groups: merge muscles of one compartment and side down to K (null: one per muscle)
file: null     # or a YAML/JSON of unit name -> group name
