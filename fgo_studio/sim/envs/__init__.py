"""robosuite environments of our own (MimicGen's task suite rebuilt on robosuite 1.5).

Each module defines one ``ManipulationEnv`` subclass; importing it registers the class with
robosuite (its ``EnvMeta`` metaclass), so ``robosuite.make(<class name>)`` finds it. A task names
the module in ``TaskSpec.env_module`` and :func:`fgo_studio.sim.env.make_env` imports it first.
"""
