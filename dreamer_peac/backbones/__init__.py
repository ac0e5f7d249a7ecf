"""Backbones as plug-ins, in three floors (nothing here is imported by this file):

    registry.py     the table name -> agent factory, method table, config folder, what it learns from;
                    the one place that names a backbone (imports each backbone folder, lazily)
    dreamer/ ddpg/ drq/
                    one folder per backbone: its agent (agent.py), nets, the adapter base its methods
                    build on, its method table (method_table.py) and its own config checks; each imports
                    contract.py and the methods' maths (dreamer_peac/methods/), never the registry
    contract.py     the agent protocol trainer.py, evaluate.py and checkpoint.py call, NonFiniteLossError
                    and the hand-over helpers; imports no backbone

docs/architecture.md draws the whole house.
"""
