defaults:
  - logger_schema
  - _self_
backends: [csv]
