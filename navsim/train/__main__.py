"""`python -m navsim.train`: train the reference VLA (flags: navsim.train.training.parse_args)."""

from locomotion.gl import configure_gl

if __name__ == "__main__":
    configure_gl()  # before anything imports mujoco
    from navsim.train.training import main

    main()
