#!/usr/bin/env python3
"""Compares two `rig experiment --json` outputs number by number (relative 1e-6, elapsed_s
ignored): the check that a refactoring changed no result.

Usage: tools/compare_experiment.py BEFORE.json AFTER.json"""
import json,sys
a=json.load(open(sys.argv[1])); b=json.load(open(sys.argv[2]))
bad=[]; n=0
def walk(x,y,path):
    global n
    if isinstance(x,dict):
        for k in x:
            if k=='elapsed_s': continue
            if k not in y: bad.append(path+'/'+k+' missing'); continue
            walk(x[k],y[k],path+'/'+k)
    elif isinstance(x,list):
        if len(x)!=len(y): bad.append(path+' len'); return
        for i,(p,q) in enumerate(zip(x,y)): walk(p,q,f'{path}[{i}]')
    elif isinstance(x,(int,float)) and not isinstance(x,bool) and x is not None:
        n+=1
        if y is None or abs(x-y)>1e-6*max(1,abs(x)): bad.append(f'{path}: {x} vs {y}')
    else:
        if x!=y: bad.append(f'{path}: {x} vs {y}')
walk(a,b,'')
print(f'{n} numbers compared; {len(bad)} differ'); print('\n'.join(bad[:20]))
sys.exit(1 if bad else 0)
