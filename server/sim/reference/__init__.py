"""The first source's yardstick (seeds/000): the variable-step reference of the same plant equations
(scipy's solve_ivp with every transition as an exact event), the reference plant for the closed loop,
`compare` (reference against fixed step, with and without compensation) and the Table 1 bench. The top
layer of server.sim: may import everything below it."""
