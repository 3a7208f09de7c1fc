"""The receding-horizon MPC of problem (15): transcription, tightening, problem, solver, controller."""
