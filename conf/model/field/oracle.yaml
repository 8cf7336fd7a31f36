# The ground-truth field (Eq. 1 with T_gt) in place of the network: the solver's ceiling.
_target_: rnnpose.models.oracle_field.OracleField
