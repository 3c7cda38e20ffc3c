"""UNIMAL robots: loading, generating and varying MetaMorph-format MJCF robots (no RL here)."""
