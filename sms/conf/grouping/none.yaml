# Every muscle-tendon unit is its own group (flat control through the group head).
name: none
params: {}     # no options
file: null     # or a YAML/JSON of unit name -> group name
