# Training starts from the SIREN initialisation.
kind: none
steps: 0
