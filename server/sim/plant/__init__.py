"""The plant (seeds/001, 3.2-3.4): crank-angle cylinder torque, the mean-value turbocharger, the
two-mass drive chain and the vehicle, the state layout and the compiled plant kernel (`kernel`), and the
`Plant` stepper (`stepper`) that advances it in fixed steps with events compensated. May import
`events`, `trucks`; nothing of the ECU, the driver or the loop."""
