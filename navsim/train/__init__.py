"""The reference VLA's training pipeline: the teacher's demonstrations and DAgger roll-outs executed in a
kinematic world (`kinematic`) seen through the Go2's head camera (`camera`), stored as records
(`record_store`), made into training tensors (`dataset`) and fitted (`training`); `evaluate` and `probe`
measure a checkpoint. It renders with MuJoCo: the entry points choose the OpenGL backend.

    python -m navsim.train --out DIR [--toy]      # train (see navsim.train.training)
    python -m navsim.train.evaluate               # kinematic success of a checkpoint
    python -m navsim.train.probe                  # can the vision tower see a blocked way?
"""
