# A quick training run to check a dataset end to end on a CPU: one epoch, at most 300 steps, validation on at
# most 20,000 datapoints during training (all at the end). Everything else is gqcnn-2017's.
kind: train
name: gqcnn-quick
epochs: 1
max_steps: 300
eval_every_epochs: 0.5
eval_max_datapoints: 20000
