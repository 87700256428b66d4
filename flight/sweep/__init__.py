"""Many lockstep flights: sweeps over a design (``flight sweep``) and gain tuning (``flight tune``)."""
