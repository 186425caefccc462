#!/bin/bash
cd /tmp/peer
./run.sh pci2d5k 2 0.005 1 1.0 0.001
./run.sh df2d5k_default 2 0.005 4 1.0
./run.sh df2d5k 2 0.005 4 1.0 0.001
./run.sh wc3d21k 3 0.011 0 1.0 1.8e-4
./run.sh pci3d21k 3 0.011 1 1.0 0.001
./run.sh df3d21k 3 0.011 4 1.0 0.001
./run.sh wc2d20k 2 0.0025 0 1.0 4.1e-5
./run.sh pci2d20k 2 0.0025 1 1.0 0.001
echo QUEUE_DONE > logs/queue.done
