import torch
from gops_dsacd.utils.policy_runner import find_apprfunc, network_notes
f="/tmp/review_diff/runs/r3"; p=find_apprfunc(f,"best"); print(network_notes(f,"best",p))
a=torch.load(p); b=torch.load("/tmp/review_diff/runs/r1/apprfunc/apprfunc_10.pkl")
print("apprfunc_0 == warm-start file:", all(torch.equal(a[k], b[k]) for k in a))
