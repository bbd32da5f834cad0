# Units of one anatomical muscle (e.g. the three deltoid heads) form a group; sides never mix.
name: anatomical
params: {}     # e.g. {k: 40} to merge muscles of one compartment and side down to K groups
file: null     # or a YAML/JSON of unit name -> group name
