"""gps-biped from Python: trained policies exported from the Rust project
(``gps_biped.policy``)."""
