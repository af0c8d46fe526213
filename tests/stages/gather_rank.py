"""``python gather_rank.py RANK WORLD PORT FOLDER``: one rank of the covariance gather test
(tests/stages/test_online_pe.py), writing what it gathered to ``FOLDER/rank<RANK>.pt``."""

import sys

import torch
import torch.distributed as dist

from vipr.stages.metrics import CovarianceEvaluation

rank, world, port, folder = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
evaluation = CovarianceEvaluation()
# Rank 0 has frames 0-3, rank 1 frames 3-5: frame 3 twice, as DistributedSampler pads shares.
frames = torch.tensor([0, 1, 2, 3]) if rank == 0 else torch.tensor([3, 4, 5])
values = frames.double()[:, None]
covariance = torch.diag_embed((1.0 + frames.double())[:, None, None].expand(-1, 2, 3))
identity = torch.tensor([1.0, 0, 0, 0]).expand(len(frames), 4)
evaluation.update(["s"] * len(frames), frames, values.expand(-1, 3), identity, torch.zeros(len(frames), 3), identity,
                  covariance)
result = evaluation.consistency()["overall"]
torch.save({"result": result, "frames": torch.cat(evaluation.frames), "covariance": torch.cat(evaluation.covariances)},
           f"{folder}/rank{rank}.pt")
dist.destroy_process_group()
