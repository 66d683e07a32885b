"""Policies: the protocol, the registry and the built-in baselines.

`make_policy("fbe", context)` or `make_policy("my_pkg.my_module:MyPolicy", context)`;
`policy_names()` lists the registered ones. Importing this package registers the built-ins.
"""

from rimbench.policies.base import (
    NEEDS,
    Policy,
    PolicyContext,
    make_policy,
    policy_class,
    policy_names,
    policy_needs,
    register_policy,
)
from rimbench.policies.fbe import FBEConfig, FBEPolicy
from rimbench.policies.oracle import OraclePolicy
from rimbench.policies.random import RandomPolicy

register_policy("random", RandomPolicy)
register_policy("oracle", OraclePolicy)
register_policy("fbe", FBEPolicy)
# torch-heavy: imported on first use
register_policy("rim", "rimbench.policies.learned:RIMPolicy")
register_policy("gru", "rimbench.policies.learned:GRUPolicy")
register_policy("episodic", "rimbench.policies.learned:EpisodicPolicy")

__all__ = ["NEEDS", "Policy", "PolicyContext", "make_policy", "policy_class", "policy_names",
           "policy_needs", "register_policy", "RandomPolicy", "OraclePolicy", "FBEConfig", "FBEPolicy"]
