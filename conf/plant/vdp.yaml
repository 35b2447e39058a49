# A single van der Pol oscillator (the first entry of each plant list); other values: the scenario's.
name: vdp
