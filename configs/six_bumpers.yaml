# simdata generate --config for the smoother's long pad-model episodes (D3 in docs/mapping.md):
# every robot carries six bumpers per unit, as mapping explore's does.
six_bumpers: 1.0
