"""Pipeline stages: one module each, one public entry function each, all pure."""
