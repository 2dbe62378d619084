"""PPO for the Bi-Touch tasks on brax (Flax networks, the whole training loop jitted).

    config      per-task PPO configs as data: presets 'cpu' (default), 'full' (GPU) and 'paper'
    resolve     a run's config checked and its env config built before anything is (ConfigError: one line)
    networks    shared-weight tactile encoder + proprio MLP policy, asymmetric critic (sees privileged)
    agent_env   what the agent sees of a task env: renamed, finite observations; brax's episode wrappers
    driver      train(task, ppo_config, env_overrides, logdir, progress_fn) around brax's ppo.train
    checkpoint  Orbax params + JSON config; load / load_policy rebuild the network from the config
    evaluation  deterministic episodes, the task's table row (markdown / JSON), video frames
    compat      the jax shim brax 0.14.2 needs (device_put_replicated), applied by driver on import
    cli         one-line errors (exit 2) and --set handling shared by train / evaluate / bench
    distributed train as several processes (hosts, GPUs) on JAX's distributed runtime

Nothing is imported here; import the submodule you need.
"""
