"""The console's I/O side: CLI, service, serial worker, emulator, store and scene."""
